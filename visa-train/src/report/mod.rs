//! What the trainer shows people: PNG plots ([`plot`]), renders of the simulated claw
//! ([`render`]) and of a Fetch episode ([`render_fetch`]), the paper's experiments ([`experiment`], [`embedding`]) and the Gaussian estimator study
//! ([`mi`]), the simulator's check against MuJoCo traces ([`simcheck`]) and the benchmarks
//! ([`bench`](mod@bench)).

pub mod bench;
pub mod embedding;
pub mod experiment;
pub mod mi;
pub mod plot;
pub mod render;
pub mod render_fetch;
pub mod simcheck;

/// Mean and sample standard deviation (÷ (n − 1), the one convention of every table and band
/// this crate writes; 0 for a single value, NaN-free for none).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, 0.0);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    (m, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::mean_std;

    #[test]
    fn the_standard_deviation_is_the_sample_one() {
        // 1, 2, 3: mean 2, sample variance (1 + 0 + 1) / 2 = 1 (the population one is 2/3).
        assert_eq!(mean_std(&[1.0, 2.0, 3.0]), (2.0, 1.0));
        assert_eq!(mean_std(&[5.0]), (5.0, 0.0));
        assert_eq!(mean_std(&[]), (0.0, 0.0));
    }
}
