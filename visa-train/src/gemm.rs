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

/// The faster precision on this machine: bf16 where AMX runs it, else f32 (where bf16 is only
/// emulated, and slower).
pub fn fastest() -> Precision {
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    if amx::available() {
        return Precision::Bf16;
    }
    Precision::F32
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
mod fma {
    use std::arch::x86_64::*;
    use std::cell::Cell;
    use std::sync::OnceLock;

    /// Rows and columns of the register block.
    const MR: usize = 6;
    const NR: usize = 16;
    /// Cache blocking: a `KC × NR` panel of B (16 KiB) stays in L1 while the A panels stream
    /// past it; an `MC × KC` block of A (96 KiB) stays in L2; `KC × NC` of B is what one
    /// packing covers (every network's width fits in one).
    const KC: usize = 256;
    const MC: usize = 96;
    const NC: usize = 2048;

    /// The rows of A past its edge, read by the last register block.
    static ZEROS: [f32; KC] = [0.0; KC];

    /// Whether to use this kernel: the CPU has AVX2 and FMA but not AVX-512F (where
    /// matrixmultiply's AVX-512 kernel is the faster one), and `VISA_NO_FMA_KERNEL` is not set
    /// (for side-by-side measurements). Asked once per process.
    pub(super) fn preferred() -> bool {
        static OK: OnceLock<bool> = OnceLock::new();
        *OK.get_or_init(|| {
            std::env::var_os("VISA_NO_FMA_KERNEL").is_none()
                && is_x86_feature_detected!("avx2")
                && is_x86_feature_detected!("fma")
                && !is_x86_feature_detected!("avx512f")
        })
    }

    thread_local! {
        /// Packed panels, reused by every product on this thread.
        static PANEL_A: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
        static PANEL_B: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    }

    /// `len` floats of `v` starting on a 64-byte boundary (a cache line per 16-float row).
    fn aligned(v: &mut Vec<f32>, len: usize) -> &mut [f32] {
        if v.len() < len + 16 {
            v.resize(len + 16, 0.0);
        }
        let off = v.as_ptr().align_offset(64).min(16);
        &mut v[off..off + len]
    }

    /// `C = alpha·op(A)·op(B) + beta·C`, as [`super::gemm`] (whose assertion bounds the shapes);
    /// `C` is not read when `beta` is 0.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn sgemm(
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
        let c = &mut c[..m * n];
        if k == 0 {
            for x in c.iter_mut() {
                *x = if beta == 0.0 { 0.0 } else { beta * *x };
            }
            return;
        }
        let mut pb_buf = PANEL_B.take();
        for jc in (0..n).step_by(NC) {
            let nc = NC.min(n - jc);
            for pc in (0..k).step_by(KC) {
                let kc = KC.min(k - pc);
                let pb = aligned(&mut pb_buf, kc * nc.next_multiple_of(NR));
                pack_b(b, b_t, k, n, pc, kc, jc, nc, pb);
                let block = Block {
                    a,
                    a_t,
                    m,
                    k,
                    n,
                    pc,
                    kc,
                    jc,
                    nc,
                    pb,
                    alpha,
                    // Later k blocks add to what the first one wrote.
                    beta: if pc == 0 { beta } else { 1.0 },
                };
                block.run(c);
            }
        }
        PANEL_B.set(pb_buf);
    }

    /// One k block (`pc..pc + kc`) of one column block (`jc..jc + nc`) of a product, B packed.
    struct Block<'a> {
        a: &'a [f32],
        a_t: bool,
        m: usize,
        k: usize,
        n: usize,
        pc: usize,
        kc: usize,
        jc: usize,
        nc: usize,
        pb: &'a [f32],
        alpha: f32,
        beta: f32,
    }

    impl Block<'_> {
        /// Adds this block's share to `C` (`m × n`).
        fn run(&self, c: &mut [f32]) {
            let Block { m, kc, nc, n, .. } = *self;
            assert_eq!(c.len(), m * n, "C");
            // op(A) = Aᵀ is packed into k-major strips; a row-major A is read where it is,
            // one pointer per row of the register block (its rows are the strips already).
            let packed = self.a_t;
            let mut pa_buf = PANEL_A.take();
            for ic in (0..m).step_by(MC) {
                let mc = MC.min(m - ic);
                let pa = aligned(&mut pa_buf, if packed { kc * mc.next_multiple_of(MR) } else { 0 });
                if packed {
                    pack_a_transposed(self.a, m, ic, mc, self.pc, kc, pa);
                }
                for jr in (0..nc).step_by(NR) {
                    for ir in (0..mc).step_by(MR) {
                        let (mr, nr) = (MR.min(mc - ir), NR.min(nc - jr));
                        let at = (ic + ir) * n + self.jc + jr;
                        // The register block's last element, (mr − 1)·n + nr − 1 past `at`, is
                        // inside `c`; every row pointer below has kc steps of `step` behind it.
                        assert!(at + (mr - 1) * n + nr <= c.len(), "register block");
                        let (rows, step): ([*const f32; MR], usize) = if packed {
                            let strip = &pa[ir * kc..][..kc * MR];
                            (std::array::from_fn(|i| strip[i..].as_ptr()), MR)
                        } else {
                            let row = |i: usize| match ic + ir + i {
                                r if r < m => self.a[r * self.k + self.pc..][..kc].as_ptr(),
                                _ => ZEROS[..kc].as_ptr(),
                            };
                            (std::array::from_fn(row), 1)
                        };
                        let sb = &self.pb[jr * kc..][..kc * NR];
                        // SAFETY: `preferred` confirmed AVX2 and FMA; the bounds are asserted
                        // and sliced above.
                        unsafe {
                            kernel(
                                kc,
                                rows,
                                step,
                                sb.as_ptr(),
                                self.alpha,
                                self.beta,
                                c.as_mut_ptr().add(at),
                                n,
                                mr,
                                nr,
                            )
                        };
                    }
                }
            }
            PANEL_A.set(pa_buf);
        }
    }

    /// Rows `ic..ic + mc` and k range `pc..pc + kc` of op(A) = Aᵀ (A stored k × m) into
    /// strips of `MR` rows, each strip k-major (`MR` floats per step of k: contiguous in A), the
    /// last strip zero-padded.
    fn pack_a_transposed(a: &[f32], m: usize, ic: usize, mc: usize, pc: usize, kc: usize, out: &mut [f32]) {
        for (s, strip) in out.chunks_exact_mut(kc * MR).enumerate() {
            let r0 = ic + s * MR;
            let height = MR.min(ic + mc - r0);
            for (p, dst) in strip.chunks_exact_mut(MR).enumerate() {
                copy_padded(dst, &a[(pc + p) * m + r0..][..height]);
            }
        }
    }

    /// Columns `jc..jc + nc` and k range `pc..pc + kc` of op(B) into strips of `NR` columns,
    /// each strip k-major (`NR` floats per step of k), the last strip zero-padded.
    #[allow(clippy::too_many_arguments)]
    fn pack_b(b: &[f32], b_t: bool, k: usize, n: usize, pc: usize, kc: usize, jc: usize, nc: usize, out: &mut [f32]) {
        for (t, strip) in out.chunks_exact_mut(kc * NR).enumerate() {
            let j0 = jc + t * NR;
            let width = NR.min(jc + nc - j0);
            if b_t {
                // op(B) = Bᵀ with B stored n × k: each column of the strip is contiguous.
                let lanes = std::array::from_fn(|j| (j < width).then(|| &b[(j0 + j) * k + pc..][..kc]));
                pack_transposed(strip, lanes, kc);
            } else {
                for (p, dst) in strip.chunks_exact_mut(NR).enumerate() {
                    copy_padded(dst, &b[(pc + p) * n + j0..][..width]);
                }
            }
        }
    }

    /// `src` at the front of `dst` and zeros after it: one step of a strip, padded at the
    /// matrix's edge.
    #[inline(always)]
    fn copy_padded(dst: &mut [f32], src: &[f32]) {
        if src.len() == dst.len() {
            dst.copy_from_slice(src);
        } else {
            let (head, tail) = dst.split_at_mut(src.len());
            head.copy_from_slice(src);
            tail.fill(0.0);
        }
    }

    /// A strip of op(B) = Bᵀ: column j of the strip is `lanes[j]` (a row of B, `kc` long;
    /// `None` past B's edge, packed as zeros), so the strip is a transpose, done 8 × 8 in
    /// registers where 8 lanes and 8 steps are whole (scalar stores at stride 16 cost a
    /// tenth of a one-thread update).
    fn pack_transposed(strip: &mut [f32], lanes: [Option<&[f32]>; NR], kc: usize) {
        for h in 0..NR / 8 {
            let half = &lanes[8 * h..8 * h + 8];
            let mut done = 0;
            if half.iter().all(Option::is_some) {
                let rows: [&[f32]; 8] = std::array::from_fn(|w| half[w].unwrap_or_default());
                done = kc / 8 * 8;
                for p in (0..done).step_by(8) {
                    // SAFETY: `preferred` confirmed AVX2.
                    unsafe { transpose8(&rows, p, &mut strip[p * NR + 8 * h..]) };
                }
            }
            for p in done..kc {
                for (w, lane) in half.iter().enumerate() {
                    strip[p * NR + 8 * h + w] = lane.map_or(0.0, |l| l[p]);
                }
            }
        }
    }

    /// `out[q·NR + w] = rows[w][p + q]` for q, w < 8: an 8 × 8 transpose in registers.
    ///
    /// # Safety
    /// AVX2 must be available (the slices are bounds-checked).
    #[target_feature(enable = "avx2")]
    unsafe fn transpose8(rows: &[&[f32]; 8], p: usize, out: &mut [f32]) {
        // SAFETY: each load reads the 8 floats of a checked subslice.
        let r: [__m256; 8] = std::array::from_fn(|w| unsafe { _mm256_loadu_ps(rows[w][p..p + 8].as_ptr()) });
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        let o = [
            _mm256_permute2f128_ps::<0x20>(u0, u4),
            _mm256_permute2f128_ps::<0x20>(u1, u5),
            _mm256_permute2f128_ps::<0x20>(u2, u6),
            _mm256_permute2f128_ps::<0x20>(u3, u7),
            _mm256_permute2f128_ps::<0x31>(u0, u4),
            _mm256_permute2f128_ps::<0x31>(u1, u5),
            _mm256_permute2f128_ps::<0x31>(u2, u6),
            _mm256_permute2f128_ps::<0x31>(u3, u7),
        ];
        for (q, v) in o.into_iter().enumerate() {
            // SAFETY: stores the 8 floats of a checked subslice.
            unsafe { _mm256_storeu_ps(out[q * NR..q * NR + 8].as_mut_ptr(), v) };
        }
    }

    /// One `MR × NR` block: `C[..mr, ..nr] = alpha·A·B + beta·C` over `kc` steps; row i of A
    /// at step p is `*rows[i].add(p·step)`, B is a packed strip; `c` is the block's first
    /// element and `ldc` the row stride of `C`.
    ///
    /// # Safety
    /// AVX2 and FMA must be available; each `rows[i]` must be readable for `kc` steps of `step`,
    /// `pb` must hold `kc·NR` floats, and `c` must be valid for the `mr × nr` block at stride
    /// `ldc`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn kernel(
        kc: usize,
        rows: [*const f32; MR],
        step: usize,
        pb: *const f32,
        alpha: f32,
        beta: f32,
        c: *mut f32,
        ldc: usize,
        mr: usize,
        nr: usize,
    ) {
        let mut acc = [[_mm256_setzero_ps(); 2]; MR];
        for p in 0..kc {
            // SAFETY: p < kc, inside every row and the strip (the function's contract).
            let b = unsafe { pb.add(p * NR) };
            let (b0, b1) = unsafe { (_mm256_loadu_ps(b), _mm256_loadu_ps(b.add(8))) };
            for (row, a) in acc.iter_mut().zip(rows) {
                let ai = unsafe { _mm256_broadcast_ss(&*a.add(p * step)) };
                row[0] = _mm256_fmadd_ps(ai, b0, row[0]);
                row[1] = _mm256_fmadd_ps(ai, b1, row[1]);
            }
        }
        let va = _mm256_set1_ps(alpha);
        if mr == MR && nr == NR {
            let vb = _mm256_set1_ps(beta);
            for (i, row) in acc.iter().enumerate() {
                for (h, v) in row.iter().enumerate() {
                    // SAFETY: inside the whole block (the function's contract).
                    unsafe {
                        let dst = c.add(i * ldc + 8 * h);
                        let ab = _mm256_mul_ps(va, *v);
                        let out = if beta == 0.0 {
                            ab
                        } else {
                            _mm256_fmadd_ps(vb, _mm256_loadu_ps(dst), ab)
                        };
                        _mm256_storeu_ps(dst, out);
                    }
                }
            }
        } else {
            let mut tile = [0.0f32; MR * NR];
            for (i, row) in acc.iter().enumerate() {
                for (h, v) in row.iter().enumerate() {
                    // SAFETY: the tile holds MR·NR floats.
                    unsafe { _mm256_storeu_ps(tile.as_mut_ptr().add(i * NR + 8 * h), _mm256_mul_ps(va, *v)) };
                }
            }
            for i in 0..mr {
                for j in 0..nr {
                    // SAFETY: i < mr, j < nr: inside the block (the function's contract).
                    unsafe {
                        let dst = c.add(i * ldc + j);
                        *dst = if beta == 0.0 {
                            tile[i * NR + j]
                        } else {
                            beta * *dst + tile[i * NR + j]
                        };
                    }
                }
            }
        }
    }
}

/// The bfloat16 bits of `x`, rounded to nearest even (NaN stays NaN).
#[inline(always)]
fn bf16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) | 0x40) as u16;
    }
    ((b + 0x7FFF + ((b >> 16) & 1)) >> 16) as u16
}

/// `x` rounded to the nearest bfloat16, as an f32.
#[inline(always)]
pub fn round_bf16(x: f32) -> f32 {
    f32::from_bits((bf16_bits(x) as u32) << 16)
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
mod pack {
    use std::arch::x86_64::*;

    /// Which operand a packing is for: both are "16 lines × 16 k-pairs" tiles, A's lines its
    /// rows (tile-major along k), B's its columns stored pair-major ("VNNI").
    #[derive(Clone, Copy, PartialEq, Eq)]
    pub(super) enum Side {
        A,
        B,
    }

    /// Packs the `lines × k` matrix `X[i][p] = src[i·ls + p·ps]`, zero-padded to a multiple
    /// of 32 lines and to `kp` along k, into `dst` as tiles of 16 lines × 16 k-pairs. Element
    /// `(i, p)` goes to word `p/2` of line `i`: for A at `((i/16)·KB + p/32)·256 + (i%16)·16
    /// + (p/2)%16`, for B at `((i/16)·KH + p/2)·16 + i%16` (KB = kp/32, KH = kp/2).
    ///
    /// One of the strides must be 1. Each 16 × 32 block is read as sixteen (masked) 32-float
    /// or thirty-two 16-float vectors, converted by `vcvtne2ps2bf16`, and transposed in
    /// registers when the storage runs across the tile's rows.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn tiles(
        src: &[f32],
        lines: usize,
        k: usize,
        ls: usize,
        ps: usize,
        kp: usize,
        dst: &mut [u32],
        side: Side,
    ) {
        let lp = lines.next_multiple_of(32);
        let (kb_n, kh) = (kp / 32, kp / 2);
        assert!(dst.len() >= lp * kh && kp >= k && (ls == 1 || ps == 1));
        assert!(lines == 0 || k == 0 || src.len() > (lines - 1) * ls + (k - 1) * ps);
        let s = src.as_ptr();
        // Lanes of a vector of `len` elements starting at `from` that lie before `end`.
        let mask = |from: usize, end: usize| -> u32 {
            if from >= end {
                0
            } else if end - from >= 32 {
                !0
            } else {
                (1u32 << (end - from)) - 1
            }
        };
        // Interleaves the two 16-bit halves of a vector: [x₀ y₀ x₁ y₁ …] from [x₀…x₁₅ y₀…y₁₅].
        let zip: [i16; 32] = core::array::from_fn(|j| {
            if j % 2 == 0 {
                (j / 2) as i16
            } else {
                16 + (j / 2) as i16
            }
        });
        let zip = _mm512_loadu_si512(zip.as_ptr().cast());
        let mut rows = [_mm512_setzero_si512(); 16];
        let ib_n = lp / 16;
        // Blocks in the order that reads the storage front to back (so the prefetcher keeps up):
        // along each line when k is contiguous, across the lines otherwise.
        for t in 0..ib_n * kb_n {
            let (ib, kb) = if ps == 1 {
                (t / kb_n, t % kb_n)
            } else {
                (t % ib_n, t / ib_n)
            };
            let i0 = ib * 16;
            {
                let p0 = kb * 32;
                let along_rows = if ps == 1 {
                    // Line i's 32 values are contiguous: one tile row (A) per line.
                    let m = mask(p0, k);
                    for (li, r) in rows.iter_mut().enumerate() {
                        let i = i0 + li;
                        *r = if i < lines && m != 0 {
                            // SAFETY: masked-off lanes are not read; the first lane is in bounds.
                            // `wrapping_add`: when fewer than 17 lanes remain, `base + 16` may lie
                            // past the allocation, which `add` may not even form (its mask is 0
                            // then, so nothing is read through it).
                            let base = s.add(i * ls + p0);
                            let lo = _mm512_maskz_loadu_ps(m as u16, base);
                            let hi = _mm512_maskz_loadu_ps((m >> 16) as u16, base.wrapping_add(16));
                            core::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo))
                        } else {
                            _mm512_setzero_si512()
                        };
                    }
                    Side::A
                } else {
                    // Each k index p holds 16 contiguous lines: one k-pair row (B) per pair.
                    let m = mask(i0, lines) as u16;
                    for (w, r) in rows.iter_mut().enumerate() {
                        let p = p0 + 2 * w;
                        let load = |p: usize| {
                            if p < k && m != 0 {
                                _mm512_maskz_loadu_ps(m, s.add(p * ps + i0))
                            } else {
                                _mm512_setzero_ps()
                            }
                        };
                        let v = _mm512_cvtne2ps_pbh(load(p + 1), load(p));
                        *r = _mm512_permutexvar_epi16(zip, core::mem::transmute::<__m512bh, __m512i>(v));
                    }
                    Side::B
                };
                if along_rows != side {
                    transpose16(&mut rows);
                }
                let out = match side {
                    Side::A => (ib * kb_n + kb) * 256,
                    Side::B => ib * kh * 16 + kb * 256,
                };
                let out = dst[out..out + 256].as_mut_ptr();
                for (j, r) in rows.iter().enumerate() {
                    _mm512_storeu_si512(out.add(16 * j).cast(), *r);
                }
            }
        }
    }

    /// Transposes a 16 × 16 matrix of 32-bit words held as sixteen rows. (The same features as
    /// [`tiles`], so that it inlines there and the rows stay in registers.)
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[inline]
    unsafe fn transpose16(r: &mut [__m512i; 16]) {
        // Within each 128-bit lane: pairs, then quads (a 4 × 4 transpose per lane), then the
        // lanes themselves.
        let mut a = [_mm512_setzero_si512(); 16];
        for i in 0..8 {
            a[2 * i] = _mm512_unpacklo_epi32(r[2 * i], r[2 * i + 1]);
            a[2 * i + 1] = _mm512_unpackhi_epi32(r[2 * i], r[2 * i + 1]);
        }
        let mut b = [_mm512_setzero_si512(); 16];
        for i in 0..4 {
            b[4 * i] = _mm512_unpacklo_epi64(a[4 * i], a[4 * i + 2]);
            b[4 * i + 1] = _mm512_unpackhi_epi64(a[4 * i], a[4 * i + 2]);
            b[4 * i + 2] = _mm512_unpacklo_epi64(a[4 * i + 1], a[4 * i + 3]);
            b[4 * i + 3] = _mm512_unpackhi_epi64(a[4 * i + 1], a[4 * i + 3]);
        }
        // b[4i + j], lane L = column 4L + j of rows 4i … 4i+3.
        for j in 0..4 {
            let x = _mm512_shuffle_i32x4::<0x88>(b[j], b[4 + j]);
            let y = _mm512_shuffle_i32x4::<0x88>(b[8 + j], b[12 + j]);
            let x2 = _mm512_shuffle_i32x4::<0xDD>(b[j], b[4 + j]);
            let y2 = _mm512_shuffle_i32x4::<0xDD>(b[8 + j], b[12 + j]);
            r[j] = _mm512_shuffle_i32x4::<0x88>(x, y);
            r[8 + j] = _mm512_shuffle_i32x4::<0xDD>(x, y);
            r[4 + j] = _mm512_shuffle_i32x4::<0x88>(x2, y2);
            r[12 + j] = _mm512_shuffle_i32x4::<0xDD>(x2, y2);
        }
    }

    /// `C = alpha·P + beta·C` over the unpadded `m × n` corner of the padded product `P`.
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
    pub(super) unsafe fn epilogue(p: &[f32], np: usize, m: usize, n: usize, alpha: f32, beta: f32, c: &mut [f32]) {
        for (row, dst) in p.chunks_exact(np).zip(c[..m * n].chunks_exact_mut(n)) {
            if beta == 0.0 {
                for (d, x) in dst.iter_mut().zip(row) {
                    *d = alpha * x;
                }
            } else {
                for (d, x) in dst.iter_mut().zip(row) {
                    *d = alpha * x + beta * *d;
                }
            }
        }
    }
}

/// Detection, permission and the tile kernel.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
mod amx {
    use std::sync::OnceLock;

    /// Whether this process may run the AMX path: the CPU has AVX-512 and AMX-BF16 and the
    /// kernel granted the tile state, and `VISA_NO_AMX` is not set. Asked once per process.
    pub(super) fn available() -> bool {
        static OK: OnceLock<bool> = OnceLock::new();
        *OK.get_or_init(detect)
    }

    fn detect() -> bool {
        use std::arch::x86_64::__cpuid_count;
        if std::env::var_os("VISA_NO_AMX").is_some() {
            return false;
        }
        // The AVX-512 parts through the standard library's detection, which also checks that
        // the OS saves the AVX-512 state (XGETBV), and with every extension the kernels use:
        // F and BW (packing), BF16 (the conversion), VL (the epilogue's 256-bit masked ops).
        let avx512 = is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512bw")
            && is_x86_feature_detected!("avx512vl")
            && is_x86_feature_detected!("avx512bf16");
        // CPUID leaf 7 EDX: bit 22 AMX-BF16, bit 24 AMX-TILE (the tile state's OS support is
        // the arch_prctl request below, which fails without it).
        let leaf = __cpuid_count(7, 0);
        let amx = leaf.edx & (1 << 22) != 0 && leaf.edx & (1 << 24) != 0;
        if !(avx512 && amx) {
            return false;
        }
        // Linux hands out the 8 KiB tile state only on request (Documentation/arch/x86/xstate.rst).
        const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
        const XFEATURE_XTILEDATA: libc::c_long = 18;
        // SAFETY: a plain system call with integer arguments.
        unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) == 0 }
    }

    /// `C (mp × np, f32) (+)= A·B` with A and B packed in tiles as [`Scratch`](super::Scratch)
    /// describes; every dimension a multiple of 32. `accumulate` loads C into the accumulators
    /// first (beta = 1), otherwise they start at zero.
    ///
    /// # Safety
    /// [`available`] must be true, and the pointers must cover those shapes.
    pub(super) unsafe fn kernel(
        mp: usize,
        kp: usize,
        np: usize,
        a: *const u32,
        b: *const u32,
        c: *mut f32,
        accumulate: bool,
    ) {
        use std::arch::asm;
        /// Palette 1, all eight tiles 16 rows × 64 bytes.
        #[repr(C, align(64))]
        struct Config([u8; 64]);
        let mut cfg = [0u8; 64];
        cfg[0] = 1;
        for t in 0..8 {
            cfg[16 + 2 * t] = 64;
            cfg[48 + t] = 16;
        }
        let cfg = Config(cfg);
        let (kb_n, kh) = (kp / 32, kp / 2);
        // Packed tiles are contiguous: 64-byte rows. C is row-major with `np` columns.
        let (st, sc) = (64usize, np * 4);
        // SAFETY: the caller guarantees AMX is enabled and the shapes; every tile load and store
        // below touches one KiB tile of A or B, or 16 rows of 64 bytes inside C.
        unsafe {
            asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack, readonly));
            for n0 in (0..np).step_by(32) {
                let (nb0, nb1) = (b.add(n0 / 16 * kh * 16), b.add((n0 / 16 + 1) * kh * 16));
                for m0 in (0..mp).step_by(32) {
                    let c0 = c.add(m0 * np + n0);
                    let c1 = c0.add(16);
                    let c2 = c0.add(16 * np);
                    let c3 = c2.add(16);
                    if accumulate {
                        asm!(
                            "tileloadd tmm0, [{c0} + {sc}*1]",
                            "tileloadd tmm1, [{c1} + {sc}*1]",
                            "tileloadd tmm2, [{c2} + {sc}*1]",
                            "tileloadd tmm3, [{c3} + {sc}*1]",
                            c0 = in(reg) c0, c1 = in(reg) c1, c2 = in(reg) c2, c3 = in(reg) c3, sc = in(reg) sc,
                            options(nostack, readonly),
                        );
                    } else {
                        asm!(
                            "tilezero tmm0",
                            "tilezero tmm1",
                            "tilezero tmm2",
                            "tilezero tmm3",
                            options(nostack, nomem)
                        );
                    }
                    let (ma0, ma1) = (a.add(m0 / 16 * kb_n * 256), a.add((m0 / 16 + 1) * kb_n * 256));
                    for kb in 0..kb_n {
                        asm!(
                            "tileloadd tmm4, [{a0} + {st}*1]",
                            "tileloadd tmm5, [{a1} + {st}*1]",
                            "tileloadd tmm6, [{b0} + {st}*1]",
                            "tileloadd tmm7, [{b1} + {st}*1]",
                            "tdpbf16ps tmm0, tmm4, tmm6",
                            "tdpbf16ps tmm1, tmm4, tmm7",
                            "tdpbf16ps tmm2, tmm5, tmm6",
                            "tdpbf16ps tmm3, tmm5, tmm7",
                            a0 = in(reg) ma0.add(kb * 256), a1 = in(reg) ma1.add(kb * 256),
                            b0 = in(reg) nb0.add(kb * 256), b1 = in(reg) nb1.add(kb * 256),
                            st = in(reg) st,
                            options(nostack, readonly),
                        );
                    }
                    asm!(
                        "tilestored [{c0} + {sc}*1], tmm0",
                        "tilestored [{c1} + {sc}*1], tmm1",
                        "tilestored [{c2} + {sc}*1], tmm2",
                        "tilestored [{c3} + {sc}*1], tmm3",
                        c0 = in(reg) c0, c1 = in(reg) c1, c2 = in(reg) c2, c3 = in(reg) c3, sc = in(reg) sc,
                        options(nostack),
                    );
                }
            }
            asm!("tilerelease", options(nostack, nomem));
        }
    }
}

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
}
