//! Exact t-SNE (van der Maaten & Hinton, 2008) to two dimensions, for the parameter-diversity
//! figures (paper Fig. 7, 8): a few hundred first-layer snapshots, so the O(n^2) form is enough.
//!
//! Affinities `p_{j|i}` with a per-point bandwidth found by bisection to the given perplexity,
//! symmetrised `p_ij = (p_{j|i} + p_{i|j}) / 2n`; Student-t `q_ij` in the embedding; gradient
//! descent on KL(P || Q) with momentum, per-parameter gains and early exaggeration.

use aerl_proto::noise::NoiseRng;

/// Squared Euclidean distances between the rows of `x`.
fn squared_distances(x: &[Vec<f32>]) -> Vec<f64> {
    let n = x.len();
    let mut d = vec![0f64; n * n];
    for i in 0..n {
        for j in i + 1..n {
            let s: f64 = x[i].iter().zip(&x[j]).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
            d[i * n + j] = s;
            d[j * n + i] = s;
        }
    }
    d
}

/// Conditional affinities `p_{j|i}` of row `i` at the bandwidth whose entropy is ln(perplexity).
fn row_affinities(d: &[f64], n: usize, i: usize, perplexity: f64, out: &mut [f64]) {
    let target = perplexity.ln();
    let (mut beta, mut lo, mut hi) = (1.0f64, 0.0f64, f64::INFINITY);
    // Distances scaled by their mean off-diagonal value keep beta near 1 for any data scale.
    let scale = d[i * n..(i + 1) * n].iter().sum::<f64>() / (n - 1).max(1) as f64;
    let scale = if scale > 0.0 { scale } else { 1.0 };
    for _ in 0..100 {
        let mut sum = 0.0;
        for j in 0..n {
            out[j] = if j == i { 0.0 } else { (-beta * d[i * n + j] / scale).exp() };
            sum += out[j];
        }
        let sum = sum.max(1e-300);
        let mut h = 0.0;
        for p in out.iter_mut().take(n) {
            *p /= sum;
            if *p > 1e-300 {
                h -= *p * p.ln();
            }
        }
        if (h - target).abs() < 1e-5 {
            break;
        }
        if h > target {
            lo = beta;
            beta = if hi.is_finite() { (beta + hi) / 2.0 } else { beta * 2.0 };
        } else {
            hi = beta;
            beta = (beta + lo) / 2.0;
        }
    }
}

/// Two-dimensional embedding of the rows of `x` (at least 2 rows of equal length).
pub fn tsne(x: &[Vec<f32>], perplexity: f64, iterations: usize, seed: u64) -> Vec<[f64; 2]> {
    let n = x.len();
    assert!(n >= 2, "t-SNE needs at least two points");
    let perplexity = perplexity.min((n - 1) as f64 / 3.0).max(1.0);
    let d = squared_distances(x);
    let mut p = vec![0f64; n * n];
    for i in 0..n {
        row_affinities(&d, n, i, perplexity, &mut p[i * n..(i + 1) * n]);
    }
    let mut sym = vec![0f64; n * n];
    for i in 0..n {
        for j in 0..n {
            sym[i * n + j] = ((p[i * n + j] + p[j * n + i]) / (2.0 * n as f64)).max(1e-12);
        }
    }
    let mut rng = NoiseRng::new(seed);
    let mut y: Vec<[f64; 2]> = (0..n).map(|_| [1e-4 * rng.standard_normal(), 1e-4 * rng.standard_normal()]).collect();
    let mut velocity = vec![[0f64; 2]; n];
    let mut gains = vec![[1f64; 2]; n];
    let mut num = vec![0f64; n * n];
    let learning_rate = (n as f64 / 12.0).max(50.0);
    for it in 0..iterations {
        let exaggeration = if it < 100 { 12.0 } else { 1.0 };
        let momentum = if it < 250 { 0.5 } else { 0.8 };
        let mut z = 0.0;
        for i in 0..n {
            for j in i + 1..n {
                let dy = [y[i][0] - y[j][0], y[i][1] - y[j][1]];
                let v = 1.0 / (1.0 + dy[0] * dy[0] + dy[1] * dy[1]);
                num[i * n + j] = v;
                num[j * n + i] = v;
                z += 2.0 * v;
            }
        }
        for i in 0..n {
            let mut g = [0f64; 2];
            for j in 0..n {
                if i == j {
                    continue;
                }
                let q = (num[i * n + j] / z).max(1e-12);
                let m = 4.0 * (exaggeration * sym[i * n + j] - q) * num[i * n + j];
                g[0] += m * (y[i][0] - y[j][0]);
                g[1] += m * (y[i][1] - y[j][1]);
            }
            for k in 0..2 {
                gains[i][k] = if (g[k] > 0.0) != (velocity[i][k] > 0.0) {
                    gains[i][k] + 0.2
                } else {
                    (gains[i][k] * 0.8).max(0.01)
                };
                velocity[i][k] = momentum * velocity[i][k] - learning_rate * gains[i][k] * g[k];
            }
        }
        for i in 0..n {
            y[i][0] += velocity[i][0];
            y[i][1] += velocity[i][1];
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three well-separated clusters in 50 dimensions stay separated in the embedding: every
    /// point is nearer its own cluster's centroid than any other's.
    #[test]
    fn separated_clusters_stay_separated() {
        let mut rng = NoiseRng::new(3);
        let mut x = Vec::new();
        for c in 0..3 {
            for _ in 0..20 {
                x.push(
                    (0..50)
                        .map(|k| (if k % 3 == c { 10.0 } else { 0.0 }) + rng.standard_normal() as f32)
                        .collect::<Vec<f32>>(),
                );
            }
        }
        let y = tsne(&x, 10.0, 500, 1);
        let centroid = |c: usize| {
            let pts = &y[c * 20..(c + 1) * 20];
            [pts.iter().map(|p| p[0]).sum::<f64>() / 20.0, pts.iter().map(|p| p[1]).sum::<f64>() / 20.0]
        };
        let cs = [centroid(0), centroid(1), centroid(2)];
        for (i, p) in y.iter().enumerate() {
            let dist = |c: &[f64; 2]| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2);
            let own = i / 20;
            assert!(
                (0..3).filter(|&c| c != own).all(|c| dist(&cs[own]) < dist(&cs[c])),
                "point {i} is nearer another cluster"
            );
        }
    }
}
