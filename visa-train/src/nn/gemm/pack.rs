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
