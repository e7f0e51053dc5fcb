//! Recipes: how a task's base parameters are made from published blobs, so that a crossover
//! child travels as its two parents and a mask seed, not as its 290 kB of values.
//!
//! A recipe is a short program for a stack machine, in postfix order:
//! - [`Step::Blob`] pushes the values of a published blob (an individual or a SAC actor blob);
//! - [`Step::Mutate`] replaces the top with `top + scale * eps(noise_seed)` over the individual
//!   (an individual of an earlier generation, e.g. an elite: `scale = s * lambda`);
//! - [`Step::Crossover`] pops the mean and then the elite and pushes their neuron-wise
//!   crossover: each output unit's weight row and bias from the elite with probability 0.5 (the
//!   mask drawn from `mask_seed`), else from the mean (paper section 3.2).
//!
//! The program must leave exactly one vector. Its wire form is a flat list, so a hostile message
//! cannot nest deeply; its length is bounded by [`MAX_RECIPE_STEPS`], so its cost is too. Learner
//! and workers both run a recipe with [`Recipe::build`], the one implementation of crossover, so
//! a worker's copy of an individual is bit for bit the learner's.

use std::borrow::Cow;

use serde::{Deserialize, Serialize};

use crate::layout::PolicyLayout;
use crate::noise::{NoiseRng, perturb};

/// Most steps a recipe may hold: a crossover child of a fresh elite takes 4 steps and each
/// generation of children of children 3 more, so four generations of them fit.
pub const MAX_RECIPE_STEPS: usize = 16;

/// One instruction of a [`Recipe`]; `B` names a blob (`BlobId` on the wire, the values in the learner).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Step<B> {
    /// Push a published blob.
    Blob(B),
    /// Replace the top with `top[..individual] + scale * eps(noise_seed)`.
    Mutate { noise_seed: u64, scale: f32 },
    /// Pop the mean, pop the elite, push `crossover(elite, mean)` with the mask of `mask_seed`.
    Crossover { mask_seed: u64 },
}

/// How a base parameter vector is made; see the module documentation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recipe<B> {
    pub steps: Vec<Step<B>>,
}

/// Why a recipe cannot be built.
#[derive(Debug, PartialEq, thiserror::Error)]
#[error("recipe: {0}")]
pub struct RecipeError(pub String);

impl<B> Recipe<B> {
    /// The blob `b` as it is.
    pub fn blob(b: B) -> Self {
        Recipe { steps: vec![Step::Blob(b)] }
    }

    /// This vector's individual mutated: `self + scale * eps(noise_seed)`.
    pub fn mutated(mut self, noise_seed: u64, scale: f32) -> Self {
        self.steps.push(Step::Mutate { noise_seed, scale });
        self
    }

    /// The crossover child of `elite` and `mean` with the mask of `mask_seed`.
    pub fn crossover(elite: Self, mean: Self, mask_seed: u64) -> Self {
        let mut steps = elite.steps;
        steps.extend(mean.steps);
        steps.push(Step::Crossover { mask_seed });
        Recipe { steps }
    }

    /// Whether it is a single blob (nothing to build).
    pub fn as_blob(&self) -> Option<&B> {
        match self.steps.as_slice() {
            [Step::Blob(b)] => Some(b),
            _ => None,
        }
    }

    /// The blobs it reads, in order (a blob read twice is listed twice).
    pub fn blobs(&self) -> impl Iterator<Item = &B> {
        self.steps.iter().filter_map(|s| match s {
            Step::Blob(b) => Some(b),
            _ => None,
        })
    }

    /// The same recipe over other names of its blobs.
    pub fn try_map<C, E>(&self, mut f: impl FnMut(&B) -> Result<C, E>) -> Result<Recipe<C>, E> {
        let steps = self
            .steps
            .iter()
            .map(|s| {
                Ok(match s {
                    Step::Blob(b) => Step::Blob(f(b)?),
                    Step::Mutate { noise_seed, scale } => Step::Mutate { noise_seed: *noise_seed, scale: *scale },
                    Step::Crossover { mask_seed } => Step::Crossover { mask_seed: *mask_seed },
                })
            })
            .collect::<Result<_, E>>()?;
        Ok(Recipe { steps })
    }

    /// Checks what a receiver cannot trust: at most [`MAX_RECIPE_STEPS`] steps, finite scales,
    /// and a program that never pops an empty stack and leaves exactly one vector.
    pub fn check(&self) -> Result<(), RecipeError> {
        let bad = |m: String| Err(RecipeError(m));
        if self.steps.len() > MAX_RECIPE_STEPS {
            return bad(format!("{} steps, at most {MAX_RECIPE_STEPS} are allowed", self.steps.len()));
        }
        let mut height = 0usize;
        for (i, s) in self.steps.iter().enumerate() {
            let (pops, pushes) = match s {
                Step::Blob(_) => (0, 1),
                Step::Mutate { scale, .. } if !scale.is_finite() => return bad(format!("step {i} mutates by {scale}")),
                Step::Mutate { .. } => (1, 1),
                Step::Crossover { .. } => (2, 1),
            };
            if height < pops {
                return bad(format!("step {i} needs {pops} vectors, the stack holds {height}"));
            }
            height = height - pops + pushes;
        }
        if height != 1 {
            return bad(format!("the steps leave {height} vectors, a recipe makes exactly one"));
        }
        Ok(())
    }
}

impl<B: AsRef<[f32]>> Recipe<B> {
    /// Runs the recipe for `layout`: a lone blob as it is (borrowed); anything else makes an
    /// individual. Every vector a `Mutate` or `Crossover` reads must hold at least an individual.
    pub fn build(&self, layout: &PolicyLayout) -> Result<Cow<'_, [f32]>, RecipeError> {
        self.check()?;
        let n = layout.individual_len();
        let individual = |v: &[f32], what: &str| {
            if v.len() < n {
                return Err(RecipeError(format!(
                    "{what} holds {} values, an individual of {layout:?} has {n}",
                    v.len()
                )));
            }
            Ok(())
        };
        let mut stack: Vec<Cow<'_, [f32]>> = Vec::with_capacity(2);
        for s in &self.steps {
            match s {
                Step::Blob(b) => stack.push(Cow::Borrowed(b.as_ref())),
                Step::Mutate { noise_seed, scale } => {
                    let base = stack.pop().expect("checked");
                    individual(&base, "a mutated vector")?;
                    let mut out = vec![0f32; n];
                    perturb(&base[..n], *noise_seed, *scale, &mut out);
                    stack.push(Cow::Owned(out));
                }
                Step::Crossover { mask_seed } => {
                    let mean = stack.pop().expect("checked");
                    let elite = stack.pop().expect("checked");
                    individual(&elite, "a crossover's elite")?;
                    individual(&mean, "a crossover's mean")?;
                    let mut out = vec![0f32; n];
                    crossover(layout, &elite[..n], &mean[..n], &mut NoiseRng::new(*mask_seed), &mut out);
                    stack.push(Cow::Owned(out));
                }
            }
        }
        Ok(stack.pop().expect("checked"))
    }
}

/// Neuron-wise uniform crossover into `out`: for every layer of the individual, each output
/// unit's weight row and bias come from `elite` with probability 0.5, else from `mean`.
pub fn crossover(layout: &PolicyLayout, elite: &[f32], mean: &[f32], rng: &mut NoiseRng, out: &mut [f32]) {
    let n = layout.individual_len();
    assert!(elite.len() == n && mean.len() == n && out.len() == n, "crossover takes individuals of {n} parameters");
    for layer in layout.individual_layers() {
        for o in 0..layer.outputs {
            let parent = if rng.uniform() < 0.5 { elite } else { mean };
            let row = layer.offset + o * layer.inputs;
            out[row..row + layer.inputs].copy_from_slice(&parent[row..row + layer.inputs]);
            let b = layer.bias_offset() + o;
            out[b] = parent[b];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAYOUT: PolicyLayout = PolicyLayout { obs_dim: 3, act_dim: 2, hidden: [40, 30] };

    fn vector(seed: u64, len: usize) -> Vec<f32> {
        let mut v = vec![0f32; len];
        crate::noise::fill_standard_normal(seed, &mut v);
        v
    }

    #[test]
    fn a_recipe_builds_what_its_steps_say_bit_for_bit() {
        let n = LAYOUT.individual_len();
        let (actor, mean) = (vector(1, LAYOUT.actor_len()), vector(2, n));
        // elite = actor + 0.02 * eps(7); child = crossover(elite, mean; mask 9).
        let elite = Recipe::blob(&actor[..]).mutated(7, 0.02);
        let child = Recipe::crossover(elite.clone(), Recipe::blob(&mean[..]), 9);
        let mut want_elite = vec![0f32; n];
        perturb(&actor[..n], 7, 0.02, &mut want_elite);
        let mut want = vec![0f32; n];
        crossover(&LAYOUT, &want_elite, &mean, &mut NoiseRng::new(9), &mut want);
        assert_eq!(bits(&elite.build(&LAYOUT).unwrap()), bits(&want_elite));
        assert_eq!(bits(&child.build(&LAYOUT).unwrap()), bits(&want));
        // A lone blob is itself, whatever its length.
        assert_eq!(bits(&Recipe::blob(&actor[..]).build(&LAYOUT).unwrap()), bits(&actor));
        // Names map without changing the program.
        let named = child.try_map(|b| Ok::<_, ()>(b.len())).unwrap();
        assert_eq!(named.blobs().copied().collect::<Vec<_>>(), vec![LAYOUT.actor_len(), n]);
        assert_eq!(named.steps.len(), 4);
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn bad_programs_are_refused_with_the_reason() {
        let n = LAYOUT.individual_len();
        let short = vec![0f32; n - 1];
        let full = vec![0f32; n];
        let err = |r: &Recipe<&[f32]>| r.build(&LAYOUT).unwrap_err().0;
        assert!(err(&Recipe { steps: vec![] }).contains("leave 0 vectors"));
        assert!(err(&Recipe { steps: vec![Step::Mutate { noise_seed: 1, scale: 0.1 }] }).contains("needs 1 vectors"));
        let two = Recipe { steps: vec![Step::Blob(&full[..]), Step::Blob(&full[..])] };
        assert!(err(&two).contains("leave 2 vectors"));
        assert!(err(&Recipe::blob(&full[..]).mutated(1, f32::NAN)).contains("mutates by NaN"));
        assert!(err(&Recipe::blob(&short[..]).mutated(1, 0.1)).contains("an individual"));
        assert!(
            err(&Recipe::crossover(Recipe::blob(&full[..]), Recipe::blob(&short[..]), 3)).contains("crossover's mean")
        );
        let mut long = Recipe::blob(&full[..]);
        for s in 0..MAX_RECIPE_STEPS as u64 {
            long = long.mutated(s, 0.1);
        }
        assert!(err(&long).contains("at most 16"));
    }

    #[test]
    fn crossover_children_hold_each_neuron_from_exactly_one_parent() {
        let n = LAYOUT.individual_len();
        let elite: Vec<f32> = (0..n).map(|i| i as f32).collect();
        let mean: Vec<f32> = (0..n).map(|i| -(i as f32) - 1.0).collect();
        let mut child = vec![0f32; n];
        let mut rng = NoiseRng::new(4);
        let (mut from_elite, mut units) = (0, 0);
        for _ in 0..20 {
            crossover(&LAYOUT, &elite, &mean, &mut rng, &mut child);
            for layer in LAYOUT.individual_layers() {
                for o in 0..layer.outputs {
                    let row = layer.offset + o * layer.inputs;
                    let idx: Vec<usize> = (row..row + layer.inputs).chain([layer.bias_offset() + o]).collect();
                    let e = idx.iter().all(|&i| child[i] == elite[i]);
                    let m = idx.iter().all(|&i| child[i] == mean[i]);
                    assert!(e ^ m, "unit {o} of a layer mixes its parents");
                    from_elite += e as usize;
                    units += 1;
                }
            }
        }
        let share = from_elite as f64 / units as f64;
        assert!((share - 0.5).abs() < 0.05, "elite share {share}");
    }
}
