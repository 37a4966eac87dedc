//! AMX tiles (Sapphire Rapids and later): the Linux permission request and the tile
//! configuration. The instructions are written as inline assembly: Rust has no stable AMX
//! intrinsics.

use std::sync::OnceLock;

/// `arch_prctl` codes and the tile-data state component (linux/arch/x86/include/uapi/asm/prctl.h).
const SYS_ARCH_PRCTL: i64 = 158;
const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
const XFEATURE_XTILEDATA: i64 = 18;

/// Whether the CPU has AMX-BF16 and the kernel granted this process the tile state (asked once:
/// the permission is per process, and every later thread inherits it).
pub fn available() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        {
            // std's detection of AMX is unstable: CPUID leaf 7 EDX bits 22 (AMX-BF16) and 24
            // (AMX-TILE).
            // (Leaf 7 reports zeros, no AMX, on CPUs that predate it.)
            let edx = std::arch::x86_64::__cpuid_count(7, 0).edx;
            if edx & (1 << 22) == 0 || edx & (1 << 24) == 0 {
                return false;
            }
            unsafe extern "C" {
                fn syscall(n: i64, ...) -> i64;
            }
            // SAFETY: arch_prctl(ARCH_REQ_XCOMP_PERM) only changes this process's xsave
            // permissions; it returns non-zero if the kernel refuses.
            unsafe { syscall(SYS_ARCH_PRCTL, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) == 0 }
        }
        #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
        false
    })
}

/// The 64-byte operand of `ldtilecfg`: palette 1, every tile 16 rows × 64 bytes.
#[repr(C, align(64))]
pub struct TileConfig([u8; 64]);

impl TileConfig {
    /// All eight tiles at their full 16 × 64 bytes.
    pub fn full() -> Self {
        let mut c = [0u8; 64];
        c[0] = 1;
        for t in 0..8 {
            c[16 + 2 * t..18 + 2 * t].copy_from_slice(&64u16.to_le_bytes());
            c[48 + t] = 16;
        }
        Self(c)
    }

    /// Loads this configuration on the calling thread (tile state is per thread).
    ///
    /// # Safety
    /// [`available`] must have returned true.
    #[cfg(target_arch = "x86_64")]
    #[inline]
    pub unsafe fn load(&self) {
        // SAFETY: the caller checked AMX; the operand is a valid 64-byte configuration.
        unsafe { std::arch::asm!("ldtilecfg [{0}]", in(reg) self.0.as_ptr(), options(nostack, readonly)) }
    }
}

/// Releases the calling thread's tile state (so that context switches stop saving 8 KiB).
///
/// # Safety
/// [`available`] must have returned true.
#[cfg(target_arch = "x86_64")]
#[inline]
pub unsafe fn release() {
    // SAFETY: AMX checked by the caller.
    unsafe { std::arch::asm!("tilerelease", options(nostack, nomem)) }
}
