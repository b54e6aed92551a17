//! Intel AMX (Advanced Matrix Extensions) tiles for bf16 matrix products, by inline assembly
//! (Rust's AMX intrinsics are unstable). Eight tile registers of 16 rows x 64 bytes;
//! `tdpbf16ps` adds a 16x32 bf16 tile times a 32x16 bf16 tile (pairs of rows interleaved,
//! "VNNI" layout) into a 16x16 f32 tile: 8192 multiply-adds (K = 32) in one instruction. This machine's
//! cores reach about 2.6 TFLOP/s with it, ten times the AVX-512 f32 GEMM.
//!
//! [`available`] checks the CPU (AMX-TILE, AMX-BF16, AVX-512) and asks Linux for permission to
//! use the tile state (`arch_prctl(ARCH_REQ_XCOMP_PERM)`), once per process. Every other
//! function here may only run after it returned true, on a thread that loaded the
//! configuration with [`TileConfig::load`].

use std::sync::OnceLock;

/// Whether this process may use AMX bf16 tiles (and the AVX-512 the kernels around them use).
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(detect)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> bool {
    use std::arch::x86_64::__cpuid_count;
    if std::env::var_os("CONDEX_NO_AMX").is_some() {
        return false;
    }
    if !(is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bw")) {
        return false;
    }
    // CPUID leaf 7: EDX bit 22 AMX-BF16, bit 24 AMX-TILE.
    let edx = __cpuid_count(7, 0).edx;
    if edx & (1 << 22) == 0 || edx & (1 << 24) == 0 {
        return false;
    }
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with these arguments only changes this process's permitted xsave
    // features; a kernel without AMX support answers with an error.
    let rc = unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) };
    if rc != 0 {
        // ENOSPC: some thread's alternate signal stack is too small for the tile state.
        tracing::info!("AMX present but Linux refused the tile state ({}): computing in f32", std::io::Error::last_os_error());
    }
    rc == 0
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}
// Off x86_64 the wrappers below compile to nothing; `available()` is false, so they never run.

/// The tile configuration every kernel here uses: palette 1, all eight tiles 16 rows of 64
/// bytes (16 f32 or 32 bf16 a row).
#[repr(C, align(64))]
pub struct TileConfig([u8; 64]);

impl TileConfig {
    pub const fn all_full() -> Self {
        let mut c = [0u8; 64];
        c[0] = 1; // palette
        let mut t = 0;
        while t < 8 {
            // colsb[t]: u16 at 16 + 2t; rows[t]: u8 at 48 + t.
            c[16 + 2 * t] = 64;
            c[48 + t] = 16;
            t += 1;
        }
        Self(c)
    }

    /// Configures this thread's tiles (and zeroes them).
    ///
    /// # Safety
    /// [`available`] must have returned true.
    #[inline]
    pub unsafe fn load(&self) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AMX (this function's contract), and `self.0` is the 64-byte tile
        // configuration, alive through the instruction.
        unsafe {
            std::arch::asm!("ldtilecfg [{}]", in(reg) self.0.as_ptr(), options(nostack, readonly))
        };
    }
}

/// Releases this thread's tile state (so context switches stop saving 8 KB of it).
///
/// # Safety
/// [`available`] must have returned true.
#[inline]
pub unsafe fn release() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the CPU has AMX (this function's contract); tilerelease touches no memory.
    unsafe {
        std::arch::asm!("tilerelease", options(nostack, nomem))
    };
}

/// tmm`T` := 0.
///
/// # Safety
/// Tiles configured ([`TileConfig::load`]).
#[inline(always)]
pub unsafe fn zero<const T: u8>() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: tiles configured (this function's contract); tilezero touches no memory.
    unsafe {
        std::arch::asm!("tilezero tmm{t}", t = const T, options(nostack, nomem))
    };
}

/// tmm`T` := 16 rows of 64 bytes from `ptr`, `stride` bytes apart.
///
/// # Safety
/// Tiles configured; the 16 rows lie in readable memory.
#[inline(always)]
pub unsafe fn load<const T: u8>(ptr: *const u8, stride: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: tiles configured and the 16 rows at `ptr`, `stride` apart, readable (this function's
    // contract).
    unsafe {
        std::arch::asm!("tileloadd tmm{t}, [{p} + {s} * 1]", t = const T, p = in(reg) ptr, s = in(reg) stride, options(nostack, readonly))
    };
}

/// 16 rows of 64 bytes at `ptr`, `stride` bytes apart := tmm`T`.
///
/// # Safety
/// Tiles configured; the 16 rows lie in writable memory nothing else uses meanwhile.
#[inline(always)]
pub unsafe fn store<const T: u8>(ptr: *mut u8, stride: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: tiles configured and the 16 rows at `ptr`, `stride` apart, writable and unshared
    // (this function's contract).
    unsafe {
        std::arch::asm!("tilestored [{p} + {s} * 1], tmm{t}", t = const T, p = in(reg) ptr, s = in(reg) stride, options(nostack))
    };
}

/// tmm`C` (16x16 f32) += tmm`A` (16x32 bf16) * tmm`B` (32x16 bf16 in pairs of rows).
///
/// # Safety
/// Tiles configured.
#[inline(always)]
pub unsafe fn dot_bf16<const C: u8, const A: u8, const B: u8>() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: tiles configured (this function's contract); tdpbf16ps touches no memory.
    unsafe {
        std::arch::asm!("tdpbf16ps tmm{c}, tmm{a}, tmm{b}", c = const C, a = const A, b = const B, options(nostack, nomem))
    };
}

/// tmm0..tmm3, the four accumulator tiles every kernel here uses, := 0.
///
/// # Safety
/// Tiles configured.
#[inline(always)]
pub unsafe fn zero_accumulators() {
    // SAFETY: tiles configured (this function's contract), all `zero` needs.
    unsafe {
        zero::<0>();
        zero::<1>();
        zero::<2>();
        zero::<3>();
    }
}

/// tmm0..tmm3 := the 16x16 f32 tiles at `at[0..4]` (their home in memory, which
/// [`store_accumulators`] writes back), rows `stride` bytes apart.
///
/// # Safety
/// Tiles configured; each tile's 16 rows of 64 bytes lie in readable memory.
#[inline(always)]
pub unsafe fn load_accumulators(at: [*mut u8; 4], stride: usize) {
    // SAFETY: tiles configured and every tile's rows readable (this function's contract), all
    // `load` needs.
    unsafe {
        load::<0>(at[0], stride);
        load::<1>(at[1], stride);
        load::<2>(at[2], stride);
        load::<3>(at[3], stride);
    }
}

/// The 16x16 f32 tiles at `at[0..4]`, rows `stride` bytes apart, := tmm0..tmm3.
///
/// # Safety
/// Tiles configured; each tile's 16 rows of 64 bytes lie in writable memory nothing else
/// uses meanwhile.
#[inline(always)]
pub unsafe fn store_accumulators(at: [*mut u8; 4], stride: usize) {
    // SAFETY: tiles configured and every tile's rows writable and unshared (this function's
    // contract), all `store` needs.
    unsafe {
        store::<0>(at[0], stride);
        store::<1>(at[1], stride);
        store::<2>(at[2], stride);
        store::<3>(at[3], stride);
    }
}

/// f32 -> bf16, rounding to nearest even (finite inputs).
#[inline(always)]
pub fn bf16(v: f32) -> u16 {
    let b = v.to_bits();
    (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// bf16 -> f32 (exact).
#[inline(always)]
pub fn f32_of_bf16(v: u16) -> f32 {
    f32::from_bits((v as u32) << 16)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_rounds_to_nearest_even() {
        assert_eq!(bf16(1.0), 0x3f80);
        assert_eq!(f32_of_bf16(bf16(-2.5)), -2.5);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1.0).
        assert_eq!(f32_of_bf16(bf16(1.0 + 1.0 / 256.0)), 1.0);
        assert_eq!(f32_of_bf16(bf16(1.0 + 3.0 / 256.0)), 1.0 + 4.0 / 256.0);
        for v in [0.1f32, -3.7, 123.456, 1e-3] {
            assert!(((f32_of_bf16(bf16(v)) - v) / v).abs() <= 1.0 / 256.0);
        }
    }

    /// One tile product against the plain sum, exact for small integers.
    #[test]
    fn a_tile_product_matches_the_plain_sum() {
        if !available() {
            eprintln!("AMX not available on this machine: the tile product is not tested here");
            return;
        }
        // a [16 x 32], b [32 x 16] -> c [16 x 16]; b packed as [16 pairs][16 cols][2].
        let a: Vec<f32> = (0..16 * 32).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let b: Vec<f32> = (0..32 * 16).map(|i| ((i * 5) % 13) as f32 - 6.0).collect();
        let a16: Vec<u16> = a.iter().map(|&v| bf16(v)).collect();
        let mut b16 = vec![0u16; 32 * 16];
        for k in 0..32 {
            for n in 0..16 {
                b16[((k / 2) * 16 + n) * 2 + k % 2] = bf16(b[k * 16 + n]);
            }
        }
        let mut c = [0f32; 256];
        // SAFETY: AMX is available (the test returned early otherwise); a16, b16 and c hold
        // the 16 rows of 64 bytes each tile reads or writes.
        unsafe {
            let cfg = TileConfig::all_full();
            cfg.load();
            zero::<0>();
            load::<4>(a16.as_ptr().cast(), 64);
            load::<5>(b16.as_ptr().cast(), 64);
            dot_bf16::<0, 4, 5>();
            store::<0>(c.as_mut_ptr().cast(), 64);
            release();
        }
        for m in 0..16 {
            for n in 0..16 {
                let want: f32 = (0..32).map(|k| a[m * 32 + k] * b[k * 16 + n]).sum();
                assert_eq!(c[m * 16 + n], want, "c[{m}][{n}]");
            }
        }
    }
}
