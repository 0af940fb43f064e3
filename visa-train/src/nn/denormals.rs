//! Flush-to-zero for the learner's arithmetic.
//!
//! Softmax tails, Adam's second moments of quiet weights and products of small gradients fall
//! into the subnormal floats (below 1.2·10⁻³⁸), where every x86 multiply or add that touches
//! one takes a microcode assist of a hundred cycles or more. Measured here, that made a ViSA
//! update at batch 256 a quarter to a third slower (`PERF.md`). Values that small are below
//! anything a learner can resolve, so, as XLA does for JAX on CPU, the learner's threads run
//! with subnormal inputs read as zero (DAZ) and subnormal results written as zero (FTZ) while
//! an update runs, and the previous mode is restored after. Acting, evaluation, the simulator
//! and the runtime never run under it, so what the robot computes is unaffected.
//!
//! The contract, stated plainly: Rust and LLVM compile every float operation for the default
//! floating-point environment, and changing MXCSR between `asm!` blocks is outside what the
//! language defines (the standard library's `_mm_setcsr` docs call it undefined behaviour).
//! What goes wrong in practice is narrow: LLVM may fold or reorder float arithmetic as if
//! subnormals were kept, so a value computed at compile time (or moved across the mode switch)
//! can differ from the same expression at run time in whether a subnormal became zero. The
//! flushed region is the learner's update: float results there feed weights and statistics,
//! never an index, a length or a pointer, so such a difference changes numbers below 1.2·10⁻³⁸
//! and nothing else. Code that needs bit-exact IEEE subnormals must not run inside
//! [`flushed`].

/// Runs `f` with subnormals flushed to zero on this thread (x86-64; elsewhere `f` runs as is).
pub fn flushed<R>(f: impl FnOnce() -> R) -> R {
    let _mode = Flush::enter();
    f()
}

/// The thread's previous floating-point control word, restored on drop.
struct Flush {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

impl Flush {
    #[cfg(target_arch = "x86_64")]
    fn enter() -> Flush {
        /// MXCSR bit 15 (flush to zero) and bit 6 (denormals are zero).
        const FTZ_DAZ: u32 = 1 << 15 | 1 << 6;
        let mut saved = 0u32;
        // SAFETY: stmxcsr/ldmxcsr read and write this thread's SSE control register through a
        // pointer to a local; only the two flush bits change.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut saved, options(nostack));
            let flushed = saved | FTZ_DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &flushed, options(nostack, readonly));
        }
        Flush { saved }
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn enter() -> Flush {
        Flush {}
    }
}

impl Drop for Flush {
    fn drop(&mut self) {
        // SAFETY: restores the value read in `enter`.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            std::arch::asm!("ldmxcsr [{}]", in(reg) &self.saved, options(nostack, readonly));
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use std::hint::black_box;

    #[test]
    fn subnormals_flush_inside_and_survive_outside() {
        let tiny = black_box(1e-39f32);
        assert!(tiny.is_subnormal());
        let inside = flushed(|| black_box(black_box(tiny) * black_box(1.0f32)));
        assert_eq!(inside, 0.0);
        // The mode is restored: the same product keeps its subnormal value.
        assert_eq!(black_box(tiny) * black_box(1.0f32), tiny);
        // Normal arithmetic is untouched.
        assert_eq!(flushed(|| black_box(1.5f32) * black_box(2.0f32)), 3.0);
    }
}
