//! The mutation rate schedule, Eq. 13:
//! `lambda = lambda_final + (lambda_start - lambda_final) * exp(-n_step / n_decay)`.

/// Eq. 13 at generation `generation` of `total` (`n_step / n_decay = generation / total`).
pub fn mutation_rate(generation: u64, total: u64, lambda_start: f64, lambda_final: f64) -> f64 {
    let frac = if total == 0 { 0.0 } else { generation as f64 / total as f64 };
    lambda_final + (lambda_start - lambda_final) * aerl_proto::detmath::exp(-frac)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq13_values() {
        // The spec's defaults: start 0.06, final 0.01.
        assert_eq!(mutation_rate(0, 1000, 0.06, 0.01), 0.06);
        let half = mutation_rate(500, 1000, 0.06, 0.01);
        assert!((half - (0.01 + 0.05 * (-0.5f64).exp())).abs() < 1e-15, "{half}");
        let end = mutation_rate(1000, 1000, 0.06, 0.01);
        assert!((end - 0.028_393_972_058_572_116).abs() < 1e-15, "{end}");
        // Monotone decreasing towards lambda_final, never below it.
        let mut last = f64::INFINITY;
        for g in (0..=5000).step_by(250) {
            let l = mutation_rate(g, 1000, 0.06, 0.01);
            assert!(l < last && l > 0.01);
            last = l;
        }
    }
}
