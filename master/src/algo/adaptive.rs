//! The adaptive module (paper section 3.2): Eq. 6 sets next generation's `N_RL` from the mean
//! rank of the RL individuals, and the external control decides with `RL_Flag` whether a SAC
//! phase runs.

/// The adaptive module's hyperparameters (paper Table 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Adaptive {
    /// `N_ALL`, the population size.
    pub n_all: usize,
    /// `chi`, the scale of Eq. 6.
    pub chi: f64,
    /// `l_min`: `N_RL >= l_min * N_ALL`.
    pub l_min: f64,
    /// `l_max`: `N_RL <= l_max * N_ALL`.
    pub l_max: f64,
    /// `v_b`, the RL threshold coefficient: a SAC phase runs when `N_RL > v_b * N_ALL`.
    pub v_b: f64,
    /// `v_max`, the RL starting coefficient: a SAC phase runs when `RL_Flag == round(v_max * N_ALL)`.
    pub v_max: f64,
}

impl Adaptive {
    /// Eq. 6: `N_RL = round(clip(chi * (N_ALL - mean rank of the RL individuals),
    /// l_min * N_ALL, l_max * N_ALL))`, ranks 1 = best. Rounds half away from zero. With no RL
    /// individual ranked, the mean rank is taken as the worst, `N_ALL`.
    pub fn next_n_rl(&self, rl_ranks: &[usize]) -> usize {
        let n = self.n_all as f64;
        let mean_rank =
            if rl_ranks.is_empty() { n } else { rl_ranks.iter().sum::<usize>() as f64 / rl_ranks.len() as f64 };
        (self.chi * (n - mean_rank)).clamp(self.l_min * n, self.l_max * n).round() as usize
    }

    /// External control: `(run a SAC phase, next RL_Flag)`. A phase runs when
    /// `N_RL_next > v_b * N_ALL` or `RL_Flag == round(v_max * N_ALL)`, and resets `RL_Flag` to 0;
    /// otherwise `RL_Flag` counts one more generation without SAC.
    pub fn control(&self, n_rl_next: usize, rl_flag: u32) -> (bool, u32) {
        let n = self.n_all as f64;
        let start = (self.v_max * n).round() as u32;
        if n_rl_next as f64 > self.v_b * n || rl_flag == start { (true, 0) } else { (false, rl_flag + 1) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: Adaptive = Adaptive { n_all: 10, chi: 1.0, l_min: 0.2, l_max: 0.5, v_b: 0.3, v_max: 0.6 };

    #[test]
    fn eq6_over_hand_made_rankings() {
        // RL individuals ranked 1..4 of 10: mean 2.5, 10 - 2.5 = 7.5, clipped to l_max * 10 = 5.
        assert_eq!(PAPER.next_n_rl(&[1, 2, 3, 4]), 5);
        // Ranked 7..10: mean 8.5 -> 1.5, clipped up to l_min * 10 = 2.
        assert_eq!(PAPER.next_n_rl(&[7, 8, 9, 10]), 2);
        // Ranked 5, 6, 8: mean 6.333 -> 3.667 -> 4.
        assert_eq!(PAPER.next_n_rl(&[5, 6, 8]), 4);
        // Mean 6.5 -> 3.5 rounds away from zero to 4; mean 7.5 -> 2.5 -> 3.
        assert_eq!(PAPER.next_n_rl(&[6, 7]), 4);
        assert_eq!(PAPER.next_n_rl(&[7, 8]), 3);
        // chi scales before the clip: chi = 0.5, ranks 1..4 -> 3.75 -> 4.
        assert_eq!(Adaptive { chi: 0.5, ..PAPER }.next_n_rl(&[1, 2, 3, 4]), 4);
        assert_eq!(PAPER.next_n_rl(&[]), 2);
    }

    #[test]
    fn rl_flag_logic() {
        // N_RL_next = 4 > v_b * N_ALL = 3: SAC runs, flag resets.
        assert_eq!(PAPER.control(4, 2), (true, 0));
        // N_RL_next = 3 is not > 3: no SAC, the flag counts up...
        assert_eq!(PAPER.control(3, 0), (false, 1));
        assert_eq!(PAPER.control(2, 5), (false, 6));
        // ...until it reaches round(v_max * N_ALL) = 6, which forces a phase.
        assert_eq!(PAPER.control(2, 6), (true, 0));
        // Walking the flag: after a phase, six generations of weak RL, then a forced phase.
        let mut flag = 0;
        let mut phases = Vec::new();
        for _ in 0..14 {
            let (sac, next) = PAPER.control(2, flag);
            phases.push(sac);
            flag = next;
        }
        let idx: Vec<usize> = phases.iter().enumerate().filter(|(_, s)| **s).map(|(i, _)| i).collect();
        assert_eq!(idx, vec![6, 13]);
    }
}
