//! GFLOP/s of the f32 products at the learner's shapes, on the kernel this machine picks
//! (`VISA_NO_FMA_KERNEL=1` forces matrixmultiply, for a side-by-side figure):
//!
//! ```sh
//! cargo run --release -p visa-train --example gemm_bench
//! VISA_NO_FMA_KERNEL=1 cargo run --release -p visa-train --example gemm_bench
//! ```
use std::time::Instant;

use visa_train::nn::gemm::{f32_backend, gemm, Precision};

fn main() {
    println!("f32 products on {}", f32_backend());
    // (m, k, n, op(A) transposed, op(B) transposed): a hidden layer's forward, the first
    // layer's, the representation layer's, a weight gradient, an input gradient.
    let shapes = [
        (256, 256, 256, false, false, "256×256 forward"),
        (256, 29, 256, false, false, "first layer (29 inputs)"),
        (256, 256, 64, false, false, "representation layer"),
        (256, 256, 256, true, false, "weight gradient Xᵀ·dY"),
        (256, 256, 256, false, true, "input gradient dY·Wᵀ"),
    ];
    for (m, k, n, a_t, b_t, what) in shapes {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0.0f32; m * n];
        let flop = 2.0 * (m * k * n) as f64;
        let reps = (4e9 / flop).ceil() as usize;
        let t = Instant::now();
        for _ in 0..reps {
            gemm(Precision::F32, m, k, n, 1.0, &a, a_t, &b, b_t, 0.0, &mut c);
        }
        let gflops = flop * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
        println!("{m:>4}×{k:>3}×{n:>3}  {gflops:6.1} GFLOP/s  {what}");
    }
}
