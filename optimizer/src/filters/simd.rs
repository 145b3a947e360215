//! Eight f64 lanes as one value, for the kernel whose loops the compiler vectorises along the
//! wrong axis (the Markovian filter: with the lane loop fully unrolled it vectorised over
//! matrix rows with gathers and scatters, measured 3× slower than this).
//!
//! [`Lanes8`] has a portable implementation ([`Portable8`], plain arrays) and, on x86-64,
//! AVX2 ([`Avx2x8`], two 256-bit registers) and AVX-512 ([`Avx512x8`], one register). Every
//! operation is a lane-wise IEEE add, subtract, multiply or divide, so all three give
//! bit-identical results; the kernels are generic over the type and instantiated inside
//! functions compiled for the matching instruction set (see `filters::run_with_isa`).
//!
//! The module is `pub(crate)` on purpose: the AVX types' methods are safe to call but execute
//! AVX2/AVX-512 instructions, so they are sound only where the CPU's support was detected.
//! Inside the crate that holds by construction — the only code naming `Avx2x8` or
//! `Avx512x8` is `run_avx2`/`run_avx512`, reached from `run_with_isa` with an [`Isa`] that
//! `filters::isa()` or `evaluate_many_with` checked — and nothing outside can name them.
//!
//! [`Isa`]: super::Isa

/// Eight lanes of f64 with lane-wise IEEE arithmetic.
pub trait Lanes8: Copy {
    fn splat(x: f64) -> Self;
    fn from_array(a: [f64; 8]) -> Self;
    fn to_array(self) -> [f64; 8];
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    /// |x| (clears the sign bit).
    fn abs(self) -> Self;
}

/// The portable implementation.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
pub struct Portable8(pub [f64; 8]);

impl Lanes8 for Portable8 {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        Self([x; 8])
    }
    #[inline(always)]
    fn from_array(a: [f64; 8]) -> Self {
        Self(a)
    }
    #[inline(always)]
    fn to_array(self) -> [f64; 8] {
        self.0
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] + o.0[l]))
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] - o.0[l]))
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] * o.0[l]))
    }
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] / o.0[l]))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Self(std::array::from_fn(|l| self.0[l].abs()))
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::Lanes8;

    /// Two AVX registers. Only constructed inside functions compiled with AVX2 enabled on a
    /// CPU that has it (checked at run time before dispatch).
    #[derive(Clone, Copy, Debug)]
    pub struct Avx2x8(__m256d, __m256d);

    impl Lanes8 for Avx2x8 {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            // SAFETY: only used on CPUs with AVX2 (see the type's documentation).
            unsafe { Self(_mm256_set1_pd(x), _mm256_set1_pd(x)) }
        }
        #[inline(always)]
        fn from_array(a: [f64; 8]) -> Self {
            // SAFETY: as above; unaligned loads from a valid array.
            unsafe { Self(_mm256_loadu_pd(a.as_ptr()), _mm256_loadu_pd(a.as_ptr().add(4))) }
        }
        #[inline(always)]
        fn to_array(self) -> [f64; 8] {
            let mut a = [0.0; 8];
            // SAFETY: as above; unaligned stores into a valid array.
            unsafe {
                _mm256_storeu_pd(a.as_mut_ptr(), self.0);
                _mm256_storeu_pd(a.as_mut_ptr().add(4), self.1);
            }
            a
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm256_add_pd(self.0, o.0), _mm256_add_pd(self.1, o.1)) }
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm256_sub_pd(self.0, o.0), _mm256_sub_pd(self.1, o.1)) }
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm256_mul_pd(self.0, o.0), _mm256_mul_pd(self.1, o.1)) }
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm256_div_pd(self.0, o.0), _mm256_div_pd(self.1, o.1)) }
        }
        #[inline(always)]
        fn abs(self) -> Self {
            // SAFETY: as above. andnot(-0.0, x) clears the sign bit, as f64::abs does.
            unsafe {
                let sign = _mm256_set1_pd(-0.0);
                Self(_mm256_andnot_pd(sign, self.0), _mm256_andnot_pd(sign, self.1))
            }
        }
    }

    /// One AVX-512 register. Only constructed inside functions compiled with AVX-512F enabled
    /// on a CPU that has it (checked at run time before dispatch).
    #[derive(Clone, Copy, Debug)]
    pub struct Avx512x8(__m512d);

    impl Lanes8 for Avx512x8 {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            // SAFETY: only used on CPUs with AVX-512F (see the type's documentation).
            unsafe { Self(_mm512_set1_pd(x)) }
        }
        #[inline(always)]
        fn from_array(a: [f64; 8]) -> Self {
            // SAFETY: as above; unaligned load from a valid array.
            unsafe { Self(_mm512_loadu_pd(a.as_ptr())) }
        }
        #[inline(always)]
        fn to_array(self) -> [f64; 8] {
            let mut a = [0.0; 8];
            // SAFETY: as above; unaligned store into a valid array.
            unsafe { _mm512_storeu_pd(a.as_mut_ptr(), self.0) };
            a
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm512_add_pd(self.0, o.0)) }
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm512_sub_pd(self.0, o.0)) }
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm512_mul_pd(self.0, o.0)) }
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm512_div_pd(self.0, o.0)) }
        }
        #[inline(always)]
        fn abs(self) -> Self {
            // SAFETY: as above.
            unsafe { Self(_mm512_abs_pd(self.0)) }
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub use x86::{Avx2x8, Avx512x8};
