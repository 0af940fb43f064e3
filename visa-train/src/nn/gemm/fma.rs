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
