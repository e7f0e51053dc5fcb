//! The population of one generation: its composition (`N_RL` RL, `N_CX` crossover, the rest ES
//! individuals), mirrored noise pairs and ranking. Crossover itself is in
//! [`aerl_proto::recipe`], which workers run too.

use serde::Serialize;

/// What kind of individual a population slot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Kind {
    /// SAC actor + mutation.
    #[serde(rename = "rl")]
    Rl,
    /// crossover(elite, ES mean) + mutation.
    #[serde(rename = "cx")]
    Crossover,
    /// ES mean + mutation.
    #[serde(rename = "es")]
    Es,
}

impl Kind {
    /// The kinds in the order a generation lists its individuals.
    pub const ALL: [Kind; 3] = [Kind::Rl, Kind::Crossover, Kind::Es];

    /// The kind's label in metrics rows and snapshots: `rl`, `cx`, `es`.
    pub fn label(self) -> &'static str {
        match self {
            Kind::Rl => "rl",
            Kind::Crossover => "cx",
            Kind::Es => "es",
        }
    }
}

/// How many individuals of each kind a generation holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Composition {
    /// `N_RL`: SAC actor + mutation.
    pub rl: usize,
    /// `N_CX = round(0.4 * N_ALL)`: crossover(elite, ES mean) + mutation.
    pub crossover: usize,
    /// The rest: ES mean + mutation.
    pub es: usize,
}

/// Fraction of the population made by crossover in the paper's presets (spec section 3).
pub const CROSSOVER_FRACTION: f64 = 0.4;

/// A composition that cannot be made.
#[derive(Debug, thiserror::Error)]
#[error("N_ALL = {n_all} cannot hold N_RL = {n_rl} RL and N_CX = {n_cx} crossover individuals; N_ALL must be at least {}", n_rl + n_cx)]
pub struct CompositionError {
    pub n_all: usize,
    pub n_rl: usize,
    pub n_cx: usize,
}

impl Composition {
    /// `N_ALL` individuals of which `n_rl` RL, `round(crossover_fraction * N_ALL)` crossover
    /// ([`CROSSOVER_FRACTION`] in the paper's presets), the rest ES.
    pub fn new(n_all: usize, n_rl: usize, crossover_fraction: f64) -> Result<Self, CompositionError> {
        let n_cx = (crossover_fraction * n_all as f64).round() as usize;
        let es = n_all.checked_sub(n_rl + n_cx).ok_or(CompositionError { n_all, n_rl, n_cx })?;
        Ok(Composition { rl: n_rl, crossover: n_cx, es })
    }

    /// `N_ALL`.
    pub fn total(&self) -> usize {
        self.rl + self.crossover + self.es
    }

    /// How many individuals of `kind` the generation holds.
    pub fn count(&self, kind: Kind) -> usize {
        match kind {
            Kind::Rl => self.rl,
            Kind::Crossover => self.crossover,
            Kind::Es => self.es,
        }
    }

    /// Mirrored groups of `kind`: `ceil(count / 2)`, each one base vector and one noise seed.
    /// For crossover, group `j` is the child `crossover(elite_j, ES mean)`.
    pub fn groups(&self, kind: Kind) -> usize {
        self.count(kind).div_ceil(2)
    }

    /// The individuals in task order (RL, crossover, ES). Within each kind they come in mirrored
    /// pairs `(+eps_j, -eps_j)` on one base; an odd count ends with one lone `+eps`, which is
    /// ranked like any other individual but enters no ES gradient (it has no mirror).
    pub fn slots(&self) -> Vec<Slot> {
        let mut out = Vec::with_capacity(self.total());
        for kind in Kind::ALL {
            let n = self.count(kind);
            for i in 0..n {
                let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                out.push(Slot { kind, group: i / 2, sign, paired: i / 2 < n / 2 });
            }
        }
        out
    }
}

/// One individual's place in a generation: its kind, its mirrored group within the kind (one
/// base vector, one noise seed and, by default, one episode seed), and its sign.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slot {
    pub kind: Kind,
    /// The group's index within its kind.
    pub group: usize,
    /// `s_i`: `+1` or `-1` (a lone individual is `+1`).
    pub sign: f32,
    /// Whether its group holds both signs (only complete pairs enter the ES gradient).
    pub paired: bool,
}

/// Rank of every individual, 1 = best fitness; ties go to the lower index (task id). NaN ranks last.
pub fn ranks(fitness: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..fitness.len()).collect();
    let key = |i: usize| if fitness[i].is_nan() { f64::NEG_INFINITY } else { fitness[i] };
    order.sort_by(|&a, &b| key(b).total_cmp(&key(a)).then(a.cmp(&b)));
    let mut rank = vec![0; fitness.len()];
    for (r, &i) in order.iter().enumerate() {
        rank[i] = r + 1;
    }
    rank
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composition_follows_the_spec_and_refuses_too_small_populations() {
        assert_eq!(Composition::new(10, 4, CROSSOVER_FRACTION).unwrap(), Composition { rl: 4, crossover: 4, es: 2 });
        assert_eq!(Composition::new(10, 2, CROSSOVER_FRACTION).unwrap().es, 4);
        assert_eq!(Composition::new(5, 1, CROSSOVER_FRACTION).unwrap(), Composition { rl: 1, crossover: 2, es: 2 });
        assert_eq!(Composition::new(6, 4, CROSSOVER_FRACTION).unwrap(), Composition { rl: 4, crossover: 2, es: 0 });
        let e = Composition::new(6, 5, CROSSOVER_FRACTION).unwrap_err().to_string();
        assert!(e.contains("N_ALL must be at least 7"), "{e}");
    }

    #[test]
    fn slots_pair_each_kind_and_leave_one_lone_individual_per_odd_kind() {
        // N_ALL 10, N_RL 3: RL 3 (one pair + a lone one), crossover 4 (two pairs), ES 3.
        let comp = Composition::new(10, 3, CROSSOVER_FRACTION).unwrap();
        let slots = comp.slots();
        let brief: Vec<(Kind, usize, f32, bool)> = slots.iter().map(|s| (s.kind, s.group, s.sign, s.paired)).collect();
        use Kind::*;
        assert_eq!(
            brief,
            vec![
                (Rl, 0, 1.0, true),
                (Rl, 0, -1.0, true),
                (Rl, 1, 1.0, false),
                (Crossover, 0, 1.0, true),
                (Crossover, 0, -1.0, true),
                (Crossover, 1, 1.0, true),
                (Crossover, 1, -1.0, true),
                (Es, 0, 1.0, true),
                (Es, 0, -1.0, true),
                (Es, 1, 1.0, false),
            ]
        );
        assert_eq!((comp.groups(Rl), comp.groups(Crossover), comp.groups(Es)), (2, 2, 2));
    }

    #[test]
    fn ranks_best_first_ties_by_task_id_nan_last() {
        assert_eq!(ranks(&[3.0, 9.0, 3.0, -1.0]), vec![2, 1, 3, 4]);
        assert_eq!(ranks(&[f64::NAN, 0.0, 5.0]), vec![3, 2, 1]);
        assert_eq!(ranks(&[]), Vec::<usize>::new());
    }
}
