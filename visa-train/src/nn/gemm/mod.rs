//! Dense matrix products for the networks, in f32 or with bf16-rounded inputs.
//!
//! Every FLOP of a learner update that matters is one of these GEMMs (`PERF.md` counts them).
//! In f32 they run on matrixmultiply's AVX-512 sgemm where the CPU has AVX-512, and on our own
//! AVX2+FMA kernel (module `fma`) where it has only AVX2 (AMD Zen 1–3, most laptops), each
//! within about ten per cent of what one core's FMA units can do (`PERF.md`).
//! [`Precision::Bf16`] rounds both inputs to bfloat16 and accumulates in f32 — what TPUs do
//! for f32 matmuls by default and what PyTorch calls `set_float32_matmul_precision("medium")`
//! — which lets CPUs with Intel AMX tiles (Sapphire Rapids and later) run the products on the
//! tile unit at several times the f32 rate. On a CPU without AMX the same rounding is applied
//! and the product runs in sgemm, so a bf16 run gives the same numbers up to summation order
//! (and the tile unit's flushing of subnormal inputs) everywhere, only slower. `VISA_NO_AMX=1` forces that path on an AMX machine.
//!
//! The AMX path is written with inline assembly (the AMX intrinsics are not stable Rust). It is
//! used only after the CPU reports AMX-BF16 and the kernel has granted this process the tile
//! state (`arch_prctl(ARCH_REQ_XCOMP_PERM)`); each product loads its tile configuration and
//! releases the tiles before it returns, so no other code ever sees tile state.

use std::cell::RefCell;

use serde::{Deserialize, Serialize};

/// How the inputs of a product are rounded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Precision {
    /// IEEE single precision throughout.
    #[default]
    F32,
    /// Inputs rounded to bfloat16 (8-bit mantissa, round to nearest even), products and sums in f32.
    Bf16,
}

impl Precision {
    /// The faster precision on this machine: bf16 where AMX runs it, else f32 (where bf16 is
    /// only emulated, and slower).
    pub fn fastest_here() -> Precision {
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        if amx::available() {
            return Precision::Bf16;
        }
        Precision::F32
    }

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Precision, String> {
        match s {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            other => Err(format!("unknown precision `{other}` (expected f32 or bf16)")),
        }
    }
}

/// Which unit runs [`Precision::Bf16`] products on this machine, for reports.
pub fn bf16_backend() -> &'static str {
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    if amx::available() {
        return "AMX tiles";
    }
    "emulated (inputs rounded, f32 sgemm)"
}

/// Which kernel runs [`Precision::F32`] products on this machine, for reports.
pub fn f32_backend() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    if fma::preferred() {
        return "AVX2+FMA 6×16 kernel";
    }
    "matrixmultiply"
}

/// `C = alpha·op(A)·op(B) + beta·C` on row-major slices; `op(X)` is `Xᵀ` when its flag is set.
/// `op(A)` is `m × k`, `op(B)` is `k × n`.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    precision: Precision,
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
    beta: f32,
    c: &mut [f32],
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm shapes");
    if m == 0 || n == 0 {
        return;
    }
    match precision {
        Precision::F32 => sgemm(m, k, n, alpha, a, a_t, b, b_t, beta, c),
        Precision::Bf16 => SCRATCH.with_borrow_mut(|s| {
            #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
            if amx::available() {
                return s.amx(m, k, n, alpha, a, a_t, b, b_t, beta, c);
            }
            s.ra.clear();
            s.ra.extend(a[..m * k].iter().map(|&x| round_bf16(x)));
            s.rb.clear();
            s.rb.extend(b[..k * n].iter().map(|&x| round_bf16(x)));
            sgemm(m, k, n, alpha, &s.ra, a_t, &s.rb, b_t, beta, c);
        }),
    }
}

#[allow(clippy::too_many_arguments)]
fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
    beta: f32,
    c: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if fma::preferred() {
        return fma::sgemm(m, k, n, alpha, a, a_t, b, b_t, beta, c);
    }
    portable_sgemm(m, k, n, alpha, a, a_t, b, b_t, beta, c);
}

/// matrixmultiply's sgemm: its AVX-512 kernel where the CPU has one, and the fallback
/// everywhere else (module `fma` replaces its AVX2 kernel).
#[allow(clippy::too_many_arguments)]
fn portable_sgemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
    beta: f32,
    c: &mut [f32],
) {
    // Row-major X (r × c) has strides (c, 1); its transpose has strides (1, c).
    let (rsa, csa) = if a_t { (1, m as isize) } else { (k as isize, 1) };
    let (rsb, csb) = if b_t { (1, k as isize) } else { (n as isize, 1) };
    // SAFETY: `gemm` asserted that these shapes and strides stay inside the slices; `c` is
    // borrowed mutably and does not alias `a` or `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// f32 products on AVX2 with FMA, for the CPUs without AVX-512 (AMD Zen 1–3, most laptops).
///
/// matrixmultiply's AVX2 kernel computes an 8 × 8 block from one vector of each operand and
/// shuffles between its multiply-adds; on Zen 3 that reaches 72–86 GFLOP/s of the 102 that one
/// core's two FMA pipes can do (`PERF.md`). This is the BLIS layout instead: a 6 × 16 block of
/// C in twelve accumulator registers, fed per step of k by two loads of packed B and six
/// broadcasts of A, so the FMA pipes rather than the load ports set the pace. B is packed into
/// zero-padded strips of 16 columns; A is read where it is when row-major (six row pointers,
/// rows past the edge pointing at zeros) and packed only when transposed, so edges cost
/// padding, not code.
#[cfg(target_arch = "x86_64")]
mod fma;

/// `x` rounded to the nearest bfloat16 (ties to even; NaN stays NaN), as an f32: `half`'s
/// conversion, which agrees bit for bit with the hand-written one it replaced on all 2³²
/// inputs (checked once, 2026-12-18).
#[inline(always)]
pub fn round_bf16(x: f32) -> f32 {
    half::bf16::from_f32(x).to_f32()
}

thread_local! {
    /// Packed operands, reused by every product on this thread (rayon's workers live for the
    /// whole run, so these are allocated once).
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

#[derive(Default)]
struct Scratch {
    /// op(A) in tiles: 16 rows × 16 words (32 bfloat16 along k), tile (row block, k block)
    /// at `(rb·KB + kb)·256` words.
    a: Vec<u32>,
    /// op(B) in tiles: 16 k-pairs × 16 columns, a word the k-pair of one column (AMX's "VNNI"
    /// layout), tile (column block, k block) at `(cb·KH + 16·kb)·16` words.
    b: Vec<u32>,
    /// The product when it cannot be written into `C` directly.
    c: Vec<f32>,
    /// Rounded copies for the emulated path.
    ra: Vec<f32>,
    rb: Vec<f32>,
}

/// Tile blocking: a 32 × 32 block of C in four 16 × 16 accumulators, k in steps of 32.
const BLOCK: usize = 32;

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
impl Scratch {
    /// Packs both operands to bfloat16 tiles, each tile one contiguous KiB (so that tile loads
    /// stream and never fight over cache sets), then runs the tile kernel: straight into `C`
    /// when the shapes are whole blocks and `alpha = 1`, `beta ∈ {0, 1}`, else through a
    /// padded product.
    #[allow(clippy::too_many_arguments)]
    fn amx(
        &mut self,
        m: usize,
        k: usize,
        n: usize,
        alpha: f32,
        a: &[f32],
        a_t: bool,
        b: &[f32],
        b_t: bool,
        beta: f32,
        c: &mut [f32],
    ) {
        let (mp, kp, np) = (
            m.next_multiple_of(BLOCK),
            k.next_multiple_of(BLOCK),
            n.next_multiple_of(BLOCK),
        );
        self.a.resize(mp * kp / 2, 0);
        self.b.resize(kp / 2 * np, 0);
        // SAFETY (all the `unsafe` below): `amx::available` confirmed AVX-512 and AMX, which the
        // target-feature functions and the tile kernel need; the buffers were sized above to
        // the padded shapes that the packing writes and the kernel reads.
        unsafe {
            // op(A)[i][p] with p along k: stored `m × k` (row i contiguous) or, transposed,
            // `k × m` (column i contiguous). Either way it is the "rows" side of `pack::tiles`.
            if a_t {
                pack::tiles(a, m, k, 1, m, kp, &mut self.a, pack::Side::A);
            } else {
                pack::tiles(a, m, k, k, 1, kp, &mut self.a, pack::Side::A);
            }
            if b_t {
                pack::tiles(b, n, k, k, 1, kp, &mut self.b, pack::Side::B);
            } else {
                pack::tiles(b, n, k, 1, n, kp, &mut self.b, pack::Side::B);
            }
            let direct = m == mp && n == np && alpha == 1.0 && (beta == 0.0 || beta == 1.0);
            if direct {
                amx::kernel(
                    mp,
                    kp,
                    np,
                    self.a.as_ptr(),
                    self.b.as_ptr(),
                    c.as_mut_ptr(),
                    beta == 1.0,
                );
            } else {
                self.c.resize(mp * np, 0.0);
                amx::kernel(mp, kp, np, self.a.as_ptr(), self.b.as_ptr(), self.c.as_mut_ptr(), false);
                pack::epilogue(&self.c, np, m, n, alpha, beta, c);
            }
        }
    }
}

/// Operand packing, compiled for AVX-512 with BF16 (only called once AMX, and so those, is
/// confirmed).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
mod pack;

/// Detection, permission and the tile kernel.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
mod amx;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// op(A)·op(B) in f64 from the given element rounding.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        m: usize,
        k: usize,
        n: usize,
        a: &[f32],
        a_t: bool,
        b: &[f32],
        b_t: bool,
        round: fn(f32) -> f32,
    ) -> Vec<f64> {
        let at = |i: usize, p: usize| round(if a_t { a[p * m + i] } else { a[i * k + p] }) as f64;
        let bt = |p: usize, j: usize| round(if b_t { b[j * k + p] } else { b[p * n + j] }) as f64;
        (0..m * n)
            .map(|ij| (0..k).map(|p| at(ij / n, p) * bt(p, ij % n)).sum())
            .collect()
    }

    /// Every transpose, ragged and whole-block shapes, alpha/beta cases, both precisions. The
    /// bf16 product must equal the exact product of the rounded inputs up to f32 summation
    /// error, whichever unit ran it.
    #[test]
    fn products_match_the_exact_product_of_the_rounded_inputs() {
        let mut rng = StdRng::seed_from_u64(1);
        let shapes = [
            (5, 7, 3),
            (1, 1, 1),
            (29, 256, 64),
            (64, 29, 32),
            (33, 65, 17),
            (64, 96, 64),
            (2, 64, 256),
        ];
        for (m, k, n) in shapes {
            for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
                for (alpha, beta) in [(1.0, 0.0), (1.0, 1.0), (0.5, -2.0)] {
                    let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                    for (precision, round) in [
                        (Precision::F32, (|x| x) as fn(f32) -> f32),
                        (Precision::Bf16, round_bf16),
                    ] {
                        let want = reference(m, k, n, &a, a_t, &b, b_t, round);
                        let mut c = c0.clone();
                        gemm(precision, m, k, n, alpha, &a, a_t, &b, b_t, beta, &mut c);
                        for (i, (got, w)) in c.iter().zip(&want).enumerate() {
                            let w = alpha as f64 * w + beta as f64 * c0[i] as f64;
                            assert!(
                                (*got as f64 - w).abs() < 1e-5 * (1.0 + k as f64),
                                "{precision} {m}×{k}×{n} a_t={a_t} b_t={b_t} α={alpha} β={beta} [{i}]: {got} vs {w}"
                            );
                        }
                    }
                }
            }
        }
    }

    /// Both f32 kernels on shapes that cross every blocking edge (k past `KC`, m past `MC`, n
    /// past `NC`, ragged strips), each transpose, and `beta = 0` over a `C` full of NaN, which
    /// must not be read.
    #[test]
    fn f32_kernels_match_the_exact_product_across_block_edges() {
        let mut rng = StdRng::seed_from_u64(2);
        let mut kernels: Vec<(&str, Sgemm)> = vec![("portable", portable_sgemm)];
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            kernels.push(("fma", fma::sgemm));
        }
        let shapes = [
            (7, 300, 19),
            (200, 33, 40),
            (13, 5, 2050),
            (97, 257, 17),
            (6, 256, 16),
            (1, 0, 3),
        ];
        for (m, k, n) in shapes {
            for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
                let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let want = reference(m, k, n, &a, a_t, &b, b_t, |x| x);
                for (name, kernel) in &kernels {
                    for (alpha, beta) in [(1.0, 0.0), (-0.5, 1.0), (2.0, 0.25)] {
                        let mut c = if beta == 0.0 { vec![f32::NAN; m * n] } else { c0.clone() };
                        kernel(m, k, n, alpha, &a, a_t, &b, b_t, beta, &mut c);
                        for (i, (got, w)) in c.iter().zip(&want).enumerate() {
                            let w = alpha as f64 * w + if beta == 0.0 { 0.0 } else { beta as f64 * c0[i] as f64 };
                            assert!(
                                (*got as f64 - w).abs() < 1e-5 * (1.0 + k as f64),
                                "{name} {m}×{k}×{n} a_t={a_t} b_t={b_t} α={alpha} β={beta} [{i}]: {got} vs {w}"
                            );
                        }
                    }
                }
            }
        }
    }

    type Sgemm = fn(usize, usize, usize, f32, &[f32], bool, &[f32], bool, f32, &mut [f32]);

    #[test]
    fn bf16_rounding_is_to_nearest_even() {
        // 1 + 2⁻⁸ is halfway between 1 and the next bfloat16 (1 + 2⁻⁷): ties go to the even 1.
        assert_eq!(round_bf16(1.0 + 1.0 / 256.0), 1.0);
        assert_eq!(round_bf16(1.0 + 3.0 / 256.0), 1.0 + 4.0 / 256.0);
        assert_eq!(round_bf16(-2.5), -2.5);
        assert!(round_bf16(f32::NAN).is_nan());
        assert_eq!(round_bf16(f32::INFINITY), f32::INFINITY);
        assert_eq!(round_bf16(f32::MAX), f32::INFINITY);
        for x in [0.1f32, -3.7, 1e-3, 12345.0] {
            assert!(((round_bf16(x) - x) / x).abs() <= 1.0 / 256.0, "{x}");
        }
    }

    #[test]
    fn precisions_parse_and_unknown_ones_are_named() {
        assert_eq!("bf16".parse::<Precision>(), Ok(Precision::Bf16));
        assert_eq!("f32".parse::<Precision>(), Ok(Precision::F32));
        assert!("fp8".parse::<Precision>().unwrap_err().contains("fp8"));
    }

    /// `n` floats in their own mapping, flush against an inaccessible page on the side
    /// `after` says (and the other side too when the floats fill whole pages): a read of one
    /// float past the operand's end (or before its start) faults at once, which no test of
    /// the numbers alone would catch. The address sanitizer and Miri need a nightly compiler,
    /// and valgrind does not decode AVX-512 or AMX; this runs the real kernels.
    #[cfg(target_os = "linux")]
    struct Guarded {
        map: *mut libc::c_void,
        map_len: usize,
        data: *mut f32,
        n: usize,
    }

    #[cfg(target_os = "linux")]
    impl Guarded {
        fn new(values: &[f32], after: bool) -> Guarded {
            let page = 4096;
            let bytes = values.len() * 4;
            let body = bytes.div_ceil(page).max(1) * page;
            let map_len = body + 2 * page;
            // SAFETY: a fresh anonymous mapping; the guard pages are its first and last.
            unsafe {
                let map = libc::mmap(
                    std::ptr::null_mut(),
                    map_len,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                    -1,
                    0,
                );
                assert_ne!(map, libc::MAP_FAILED, "mmap");
                let base = map as *mut u8;
                assert_eq!(libc::mprotect(map, page, libc::PROT_NONE), 0);
                assert_eq!(
                    libc::mprotect(base.add(page + body) as *mut _, page, libc::PROT_NONE),
                    0
                );
                let start = if after {
                    base.add(page + body - bytes)
                } else {
                    base.add(page)
                };
                let data = start as *mut f32;
                std::ptr::copy_nonoverlapping(values.as_ptr(), data, values.len());
                Guarded {
                    map,
                    map_len,
                    data,
                    n: values.len(),
                }
            }
        }

        fn get(&self) -> &[f32] {
            // SAFETY: `n` initialised floats inside the mapping, which lives as long as `self`.
            unsafe { std::slice::from_raw_parts(self.data, self.n) }
        }

        fn get_mut(&mut self) -> &mut [f32] {
            // SAFETY: as `get`, borrowed mutably through `self`.
            unsafe { std::slice::from_raw_parts_mut(self.data, self.n) }
        }
    }

    #[cfg(target_os = "linux")]
    impl Drop for Guarded {
        fn drop(&mut self) {
            // SAFETY: the mapping made in `new`.
            unsafe {
                libc::munmap(self.map, self.map_len);
            }
        }
    }

    /// Every kernel (both f32 ones, and the bf16 path: AMX where the CPU has it) reads and
    /// writes only inside its operands: each operand sits flush against an inaccessible page,
    /// after its end and then before its start, on shapes whose k leaves a partial block of 32
    /// (and of 16, the AMX packing's edge), every transpose; and the results still match.
    #[test]
    #[cfg(target_os = "linux")]
    fn kernels_stay_inside_their_operands() {
        let mut rng = StdRng::seed_from_u64(9);
        let mut f32_kernels: Vec<(&str, Sgemm)> = vec![("portable", portable_sgemm)];
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            f32_kernels.push(("fma", fma::sgemm));
        }
        for (m, k, n) in [
            (1, 1, 1),
            (3, 7, 5),
            (16, 15, 16),
            (17, 33, 31),
            (29, 47, 64),
            (64, 64, 64),
            (5, 100, 3),
        ] {
            for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
                let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let want = reference(m, k, n, &a, a_t, &b, b_t, |x| x);
                for after in [true, false] {
                    let (ga, gb) = (Guarded::new(&a, after), Guarded::new(&b, after));
                    for (name, kernel) in &f32_kernels {
                        let mut gc = Guarded::new(&vec![0.0; m * n], after);
                        kernel(m, k, n, 1.0, ga.get(), a_t, gb.get(), b_t, 0.0, gc.get_mut());
                        for (got, w) in gc.get().iter().zip(&want) {
                            assert!((*got as f64 - w).abs() < 1e-4 * (1.0 + k as f64), "{name} {m}×{k}×{n}");
                        }
                    }
                    let mut gc = Guarded::new(&vec![0.0; m * n], after);
                    gemm(
                        Precision::Bf16,
                        m,
                        k,
                        n,
                        1.0,
                        ga.get(),
                        a_t,
                        gb.get(),
                        b_t,
                        0.0,
                        gc.get_mut(),
                    );
                    let rounded = reference(m, k, n, &a, a_t, &b, b_t, round_bf16);
                    for (got, w) in gc.get().iter().zip(&rounded) {
                        assert!((*got as f64 - w).abs() < 1e-4 * (1.0 + k as f64), "bf16 {m}×{k}×{n}");
                    }
                }
            }
        }
    }
}
