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
