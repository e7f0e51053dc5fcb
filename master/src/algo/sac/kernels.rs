//! The CPU kernels of the SAC update: one-pass loops over slices for the small operations whose
//! torch forms cost their dispatch more than their arithmetic (at `[256, 6]` and `[256, 256]`),
//! the tensors' values as slices, and the split of a batch's rows between the update's two
//! threads. Each kernel's torch twin, the readable form of the same math that the tests check
//! it against, sits beside the caller that chooses between them (`loss_gradients`, `networks`).
//!
//! # Safety
//!
//! The SAC learner's unsafe primitives are in this file: the tensor views ([`values`],
//! [`values_mut`]) and the row split ([`SideRows`]). Every `unsafe` block elsewhere in the module
//! calls one of them (or `flat_adam::FlatAdam::apply`, built on them) and names the rule below
//! that it keeps.
//!
//! 1. **Reading a tensor** ([`values`]): no thread writes the values while the slice lives. In an
//!    update, what two threads read at once (the batch, the actor's pass and sample, a critic's
//!    pass and weights) is written by neither; what a thread writes is a new tensor of its own
//!    ([`Fresh`]), its own critic's block of the twin parameters (disjoint from the other's), or
//!    its own rows of a shared output ([`SideRows`]).
//! 2. **Writing a tensor in place** ([`values_mut`]): no other reference to those values lives
//!    meanwhile (no slice, no other thread's operation on a view of them).
//! 3. **New outputs** are [`Fresh`]: the only handle on their storage, so that writing them needs
//!    no promise; outputs that both threads fill are split by a [`RowPartition`], whose sides
//!    are disjoint by construction, into two [`SideRows`] that each write only their own rows.
//!    They are zeroed when made, so no slice ever covers uninitialised memory, and the kernels
//!    write every value before anything reads it.
//!
//! Miri runs the slice kernels and the row split (`cargo +nightly miri test -p aerl-master --lib
//! sac::tests::miri`, through `scripts/miri.sh`), on buffers of its own. It cannot run the
//! tensor views themselves: their storage is libtorch's, behind a foreign call Miri does not
//! execute. Valgrind's memcheck runs them (`scripts/valgrind.sh`: the SAC tests, reads of
//! memory nothing wrote and accesses outside an allocation). With the zeroing taken out, it
//! found no value read before a kernel wrote it.

use std::sync::Arc;

use aerl_proto::layout::{LOG_STD_MAX, LOG_STD_MIN};
use tch::{Device, Kind, Tensor};

/// Whether `tensors` are CPU tensors outside autograd (for the one-pass CPU loops).
pub fn on_cpu(tensors: &[&Tensor]) -> bool {
    tensors.iter().all(|t| t.device() == Device::Cpu && !t.requires_grad())
}

/// Checks that `t` is a contiguous f32 CPU tensor; its value count.
fn checked(t: &Tensor) -> usize {
    assert!(t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous(), "a contiguous f32 CPU tensor");
    t.numel()
}

/// The values of a contiguous f32 CPU tensor.
///
/// # Safety
/// Rule 1: no thread writes these values while the slice lives.
pub unsafe fn values(t: &Tensor) -> &[f32] {
    let n = checked(t);
    if n == 0 {
        // An empty tensor may have no storage at all (a null `data_ptr`).
        return &[];
    }
    // SAFETY: `data_ptr` points at `n` f32 values that live as long as `t`; nobody writes them
    // meanwhile (the caller's promise).
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, n) }
}

/// The values of a contiguous f32 CPU tensor, to write in place.
///
/// # Safety
/// Rule 2: no other reference to these values (through this handle or any other) lives while
/// the slice does.
pub unsafe fn values_mut(t: &mut Tensor) -> &mut [f32] {
    let n = checked(t);
    if n == 0 {
        return &mut [];
    }
    // SAFETY: as in `values`, and the slice is the only reference (the caller's promise).
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
}

/// A new contiguous f32 CPU tensor, the only handle on its storage: its values are written
/// through [`Fresh::values_mut`] without a promise (rule 3), then it becomes a plain tensor.
pub struct Fresh(Tensor);

impl Fresh {
    /// A tensor of `shape`, zeroed (so that no slice ever covers uninitialised values; the
    /// kernels write every value before anything reads it).
    pub fn new(shape: &[i64]) -> Self {
        Fresh(Tensor::zeros(shape, (Kind::Float, Device::Cpu)))
    }

    /// Its values.
    pub fn values_mut(&mut self) -> &mut [f32] {
        // SAFETY: `self.0` is the only handle on the storage (made here, never cloned while it
        // is `Fresh`), and the slice borrows `self` exclusively.
        unsafe { values_mut(&mut self.0) }
    }

    /// The tensor, written.
    pub fn into_tensor(self) -> Tensor {
        self.0
    }
}

/// The rows `0..n` of a batch split between two sides (the two critics: each row's `dQ/da`
/// runs through its minimum critic alone): each row is on exactly one side, by construction.
pub struct RowPartition {
    sides: [Arc<[i64]>; 2],
    rows: usize,
}

impl RowPartition {
    /// Row `b` of `0..n` goes to side 1 where `second(b)`, else to side 0; each side ascending.
    pub fn by(n: usize, mut second: impl FnMut(usize) -> bool) -> Self {
        let mut sides = [Vec::with_capacity(n), Vec::with_capacity(n)];
        for b in 0..n {
            sides[second(b) as usize].push(b as i64);
        }
        RowPartition { sides: sides.map(Arc::from), rows: n }
    }

    /// The rows of side `j` (0 or 1), ascending.
    pub fn side(&self, j: usize) -> &[i64] {
        &self.sides[j]
    }

    /// A new `[n, width]` output, its rows split between the sides: each [`SideRows`] writes
    /// only its own side's rows, and [`SideRows::reunite`] gives the tensor back once both are
    /// done. Until then no other handle on it exists.
    pub fn outputs(&self, width: usize) -> [SideRows<Tensor>; 2] {
        // Zeroed, as a `Fresh` is.
        let tensor = Tensor::zeros([self.rows as i64, width as i64], (Kind::Float, Device::Cpu));
        let ptr = tensor.data_ptr() as *mut f32;
        // SAFETY: the new tensor holds `n * width` values, kept alive by its handles, which only
        // the two sides hold until they are reunited.
        unsafe { self.split([tensor.shallow_clone(), tensor], ptr, width) }
    }

    /// The rows of the `[n, width]` values at `ptr` split between the sides, side `j` holding
    /// `keep[j]`.
    ///
    /// # Safety
    /// `ptr` points at `n * width` f32 values that stay valid while either `keep` lives, and
    /// nothing but the two sides reads or writes them until [`SideRows::reunite`].
    pub(super) unsafe fn split<S>(&self, keep: [S; 2], ptr: *mut f32, width: usize) -> [SideRows<S>; 2] {
        let mut side = 0;
        keep.map(|keep| {
            side += 1;
            SideRows { keep, ptr, width, rows: self.sides[side - 1].clone(), side: side - 1 }
        })
    }
}

/// One side's rows of a [`RowPartition::outputs`] tensor: the right to write them, and nothing
/// else of it. `S` keeps the values alive (a tensor handle).
pub struct SideRows<S = Tensor> {
    keep: S,
    ptr: *mut f32,
    width: usize,
    rows: Arc<[i64]>,
    side: usize,
}

// SAFETY: the pointer is into values that `keep` keeps alive, and a `SideRows` writes only its
// side's rows, which the partition's other side does not have (rule 3).
unsafe impl<S: Send> Send for SideRows<S> {}

impl<S> SideRows<S> {
    /// How many rows this side has.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether this side has no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The batch row of this side's `k`-th row.
    pub fn row(&self, k: usize) -> usize {
        self.rows[k] as usize
    }

    /// The `k`-th row of this side (batch row `rows[k]`).
    pub fn row_mut(&mut self, k: usize) -> &mut [f32] {
        let r = self.rows[k] as usize;
        // SAFETY: row `r` lies in the `[n, width]` values (the partition's rows are below `n`),
        // belongs to this side alone, and the slice borrows `self` exclusively.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(r * self.width), self.width) }
    }

    /// What kept the values alive (the output tensor), once both sides of one split are done.
    pub fn reunite(a: SideRows<S>, b: SideRows<S>) -> S {
        assert!(a.ptr == b.ptr && a.side != b.side, "the two sides of one output");
        drop(b);
        a.keep
    }
}

/// `a = tanh(u)`, `u = mean + std eps` with `l = clamp(log_std)`, per value: `noise = std eps`,
/// `inside = [l == log_std]`, and per row of `dims` values `logp = sum (-eps^2 / 2 - l - log(2
/// pi) / 2 - log_det)`. The exact `log_det = log(1 - tanh(u)^2) = 2 (log 2 - |u| - log(1 +
/// e^{-2|u|}))`, with `tanh(u) = sign(u) (1 - e^{-2|u|}) / (1 + e^{-2|u|})` from `expm1`, so that a
/// small `|u|` keeps its precision, and `keep = 1`; with `squash_epsilon > 0`, `log_det =
/// log(1 - tanh(u)^2 + squash_epsilon)` and `keep = (1 - tanh(u)^2) / (1 - tanh(u)^2 +
/// squash_epsilon)`, both from the exact `1 - tanh(u)^2 = e^{log_det}`.
pub fn squash(
    dims: usize,
    [m, ls, e]: [&[f32]; 3],
    squash_epsilon: f32,
    [a, noise, inside, keep]: [&mut [f32]; 4],
    logp: &mut [f32],
) {
    let (ln_2, half_ln_2pi) = (std::f32::consts::LN_2, 0.5 * (2.0 * std::f32::consts::PI).ln());
    for (r, logp) in logp.iter_mut().enumerate() {
        let mut sum = 0f32;
        for k in r * dims..(r + 1) * dims {
            let l = ls[k].clamp(LOG_STD_MIN, LOG_STD_MAX);
            let z = l.exp() * e[k];
            let u = m[k] + z;
            let em = (-2.0 * u.abs()).exp_m1();
            a[k] = (-em / (2.0 + em)).copysign(u);
            let exact = 2.0 * (ln_2 - u.abs() - (2.0 + em).ln());
            let log_det = if squash_epsilon == 0.0 {
                keep[k] = 1.0;
                exact
            } else {
                let jacobian = exact.exp();
                let padded = jacobian + squash_epsilon;
                keep[k] = jacobian / padded;
                padded.ln()
            };
            sum += -0.5 * e[k] * e[k] - l - half_ln_2pi - log_det;
            noise[k] = z;
            inside[k] = (l == ls[k]) as u8 as f32;
        }
        *logp = sum;
    }
}

/// The squashed sample's backward and the heads' product for one batch row: from `dL/da` (`da`)
/// and the row's `a`, `noise`, `inside`, `keep` (each `|A|` values), `du = da (1 - a^2) + 2 c a
/// keep` and `dlog_std = (du noise - c) inside` into `g = [du, dlog_std]`, then `dz2 = [h2 > 0]
/// sum_k g_k w_k` over the heads' `2|A|` weight rows `w` ([`head_row`]).
pub fn head_backward_row(
    da: &[f32],
    [a, noise, inside, keep]: [&[f32]; 4],
    c: f32,
    w: &[&[f32]],
    h2: &[f32],
    g: &mut [f32],
    dz2: &mut [f32],
) {
    let acts = da.len();
    for k in 0..acts {
        let du = da[k] * (1.0 - a[k] * a[k]) + a[k] * (2.0 * c) * keep[k];
        g[k] = du;
        g[acts + k] = (du * noise[k] - c) * inside[k];
    }
    head_row(g, w, h2, dz2);
}

/// `out_i = [h_i > 0] sum_k g_k w_k[i]` over the rows `w_k` in `k` order, sixteen columns at a
/// time in registers: by AVX2 where the CPU has it, else by the baseline's vector unit, the same
/// operations in the same order (a product, then a sum; no fused multiply-add), so the same bits
/// on any thread and CPU.
pub fn head_row(g: &[f32], w: &[&[f32]], h: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2.
        return unsafe { head_row_avx2(g, w, h, out) };
    }
    head_row_values(g, w, h, out)
}

/// [`head_row`]'s arithmetic, written once for both vector units.
#[inline(always)]
pub(super) fn head_row_values(g: &[f32], w: &[&[f32]], h: &[f32], out: &mut [f32]) {
    const C: usize = 16;
    let whole = out.len() - out.len() % C;
    for c in (0..whole).step_by(C) {
        let mut acc = [0f32; C];
        for (&g, w) in g.iter().zip(w) {
            for (a, &w) in acc.iter_mut().zip(&w[c..c + C]) {
                *a += g * w;
            }
        }
        for ((o, a), &h) in out[c..c + C].iter_mut().zip(acc).zip(&h[c..c + C]) {
            *o = where_positive(h, a);
        }
    }
    for i in whole..out.len() {
        out[i] = where_positive(h[i], g.iter().zip(w).fold(0.0, |a, (&g, w)| a + g * w[i]));
    }
}

/// [`head_row_values`] in AVX2's 8-wide vectors.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn head_row_avx2(g: &[f32], w: &[&[f32]], h: &[f32], out: &mut [f32]) {
    head_row_values(g, w, h, out)
}

/// `out[r, k] = sum_i [h_i > 0] dz_i w_a[k, i]` with `h` row `rows[r]` of `h1` and `dz` row `r`
/// of `dz1` (masked in place), all rows `width` wide: `dL/da` of each row from `dL/dh1`. Each
/// sum is eight partial sums (SIMD lane `i % 8`, [`lane_sums`]) added pairwise in a fixed order,
/// then the tail past the last whole eight: the same bits on every CPU.
pub fn action_rows(rows: &[i64], width: usize, h1: &[f32], dz1: &mut [f32], w_a: &[f32], out: &mut [f32]) {
    let acts = w_a.len() / width;
    let whole = width - width % 8;
    // Four actions' weight rows at a time (the last group repeats its last row where it is
    // short), the same for every batch row.
    let groups: Vec<(usize, [&[f32]; 4])> = (0..acts)
        .step_by(4)
        .map(|k0| (k0, std::array::from_fn(|j| &w_a[(k0 + j).min(acts - 1) * width..][..width])))
        .collect();
    for ((d, &b), out) in dz1.chunks_exact_mut(width).zip(rows).zip(out.chunks_exact_mut(acts)) {
        relu_mask(d, &h1[b as usize * width..][..width]);
        for &(k0, w) in &groups {
            let acc = lane_sums(&d[..whole], w.map(|w| &w[..whole]));
            for (j, o) in out[k0..acts.min(k0 + 4)].iter_mut().enumerate() {
                let (a, tail) = (&acc[j], d[whole..].iter().zip(&w[j][whole..]).fold(0.0, |s, (d, w)| s + d * w));
                *o = (((a[0] + a[4]) + (a[2] + a[6])) + ((a[1] + a[5]) + (a[3] + a[7]))) + tail;
            }
        }
    }
}

/// `acc[j][l] = sum_c d[8c + l] w_j[8c + l]` in `c` order, each term a product then a sum (no
/// fused multiply-add): by AVX2 registers where the CPU has them, else by arrays, the same
/// bits. `d` and the `w_j` are whole eights long.
pub fn lane_sums(d: &[f32], w: [&[f32]; 4]) -> [[f32; 8]; 4] {
    assert!(d.len().is_multiple_of(8) && w.iter().all(|w| w.len() == d.len()), "whole eights of equal length");
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2; the lengths are checked above.
        return unsafe { lane_sums_avx2(d, w) };
    }
    lane_sums_portable(d, w)
}

/// [`lane_sums`] by arrays (the compiler's vector unit of the baseline).
pub(super) fn lane_sums_portable(d: &[f32], w: [&[f32]; 4]) -> [[f32; 8]; 4] {
    let mut acc = [[0f32; 8]; 4];
    for (c, d) in d.chunks_exact(8).enumerate() {
        for (acc, w) in acc.iter_mut().zip(&w) {
            for (l, (a, w)) in acc.iter_mut().zip(&w[8 * c..8 * c + 8]).enumerate() {
                *a += d[l] * w;
            }
        }
    }
    acc
}

/// [`lane_sums`] in AVX2 registers, one per action.
///
/// # Safety
/// The CPU has AVX2, and `d` and each `w_j` hold the same whole number of eights.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn lane_sums_avx2(d: &[f32], w: [&[f32]; 4]) -> [[f32; 8]; 4] {
    use std::arch::x86_64::*;
    let mut acc = [[0f32; 8]; 4];
    // SAFETY: every load reads eight values below `d.len()`, which each `w_j` has too.
    unsafe {
        let mut r = [_mm256_setzero_ps(); 4];
        for c in (0..d.len()).step_by(8) {
            let dv = _mm256_loadu_ps(d.as_ptr().add(c));
            for (r, w) in r.iter_mut().zip(&w) {
                *r = _mm256_add_ps(*r, _mm256_mul_ps(dv, _mm256_loadu_ps(w.as_ptr().add(c))));
            }
        }
        for (a, r) in acc.iter_mut().zip(r) {
            _mm256_storeu_ps(a.as_mut_ptr(), r);
        }
    }
    acc
}

/// `z = max(z + b, 0)` on every row of `z` (rows as wide as `b`), keeping a NaN as torch's ReLU
/// does.
#[expect(clippy::neg_cmp_op_on_partial_ord, reason = "!(s < 0) is true for a NaN, which must stay a NaN")]
pub fn bias_relu(z: &mut [f32], b: &[f32]) {
    for row in z.chunks_exact_mut(b.len()) {
        for (z, &b) in row.iter_mut().zip(b) {
            let s = *z + b;
            *z = keep_if(!(s < 0.0), s);
        }
    }
}

/// The critic fit's output gradients, per batch row: `err = Q - y`, `dL/dQ = err / B` and
/// `dL/dz2 = dL/dQ w3^T [h2 > 0]` (rows of `h2`'s width); returns `sum err^2` in f64.
pub fn fit_output(q: &[f32], y: &[f32], h2: &[f32], w3: &[f32], dq: &mut [f32], dz2: &mut [f32]) -> f64 {
    let (rows, width) = (q.len(), w3.len());
    let mut sum = 0f64;
    for b in 0..rows {
        let err = q[b] - y[b];
        sum += (err as f64) * (err as f64);
        dq[b] = err / rows as f32;
        masked_scale(&mut dz2[b * width..][..width], &h2[b * width..][..width], w3, dq[b]);
    }
    sum
}

/// The actor loss's SAC part over the batch: `(sum (alpha logp - min(q0, q1)), sum logp)` in
/// f64, and the rows where critic 1 is the minimum (side 1; a tie goes to critic 0).
pub fn clipped_q(q0: &[f32], q1: &[f32], logp: &[f32], alpha: f64) -> (f64, f64, RowPartition) {
    let (mut loss, mut logp_sum) = (0f64, 0f64);
    for b in 0..q0.len() {
        loss += alpha * logp[b] as f64 - q0[b].min(q1[b]) as f64;
        logp_sum += logp[b] as f64;
    }
    (loss, logp_sum, RowPartition::by(q0.len(), |b| q0[b] > q1[b]))
}

/// What the soft target reads per row: the minibatch's reward `r` and `terminated` flag `d`,
/// the two target critics' `q` at `(s', a')` and `logp = log pi(a'|s')`.
pub struct SoftTargetRows<'a> {
    pub reward: &'a [f32],
    pub terminated: &'a [f32],
    pub q0: &'a [f32],
    pub q1: &'a [f32],
    pub logp: &'a [f32],
}

/// `y = r + gamma (1 - d) (min(q0, q1) - alpha logp)` per row, in f32 and torch's order of
/// operations; a NaN in either `q` stays a NaN.
pub fn soft_target(x: SoftTargetRows<'_>, gamma: f32, alpha: f32, y: &mut [f32]) {
    let SoftTargetRows { reward: r, terminated: d, q0, q1, logp } = x;
    for b in 0..y.len() {
        let q = if q1[b] < q0[b] || q1[b].is_nan() { q1[b] } else { q0[b] };
        y[b] = r[b] + (1.0 - d[b]) * gamma * (q - logp[b] * alpha);
    }
}

/// `out_i = c w_i [h_i > 0]`: a row of `dL/dz2 = dL/dQ w3^T` through the ReLU at `h2`.
pub fn masked_scale(out: &mut [f32], h: &[f32], w: &[f32], c: f32) {
    for ((o, &h), &w) in out.iter_mut().zip(h).zip(w) {
        *o = where_positive(h, c * w);
    }
}

/// `d_i = d_i [h_i > 0]`, in place.
pub fn relu_mask(d: &mut [f32], h: &[f32]) {
    for (d, &h) in d.iter_mut().zip(h) {
        *d = where_positive(h, *d);
    }
}

/// `x` where `h > 0`, else `+0.0`.
#[inline(always)]
fn where_positive(h: f32, x: f32) -> f32 {
    keep_if(h > 0.0, x)
}

/// `x` if `keep`, else `+0.0`, as a bit mask rather than a branch: a ReLU's pattern is close to
/// random, so a branch mispredicts on about every other value, and the mask vectorises.
#[inline(always)]
fn keep_if(keep: bool, x: f32) -> f32 {
    f32::from_bits(x.to_bits() & (keep as u32).wrapping_neg())
}
