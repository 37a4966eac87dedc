//! Memory limits: every size a user gives is turned into a byte estimate and checked here before
//! anything is allocated, so an absurd value is a one-line error naming the key instead of an
//! out-of-memory abort or a capacity-overflow panic.
//!
//! The memory available to the process is the lower of the cgroup limit (v2 `memory.max` minus
//! `memory.current`, or v1 `memory.limit_in_bytes` minus `memory.usage_in_bytes`) and the kernel's
//! `MemAvailable`; the environment variable `MBNS_MAX_MEMORY` (e.g. `8G`) replaces it, and
//! [`set_max_memory`] (the CLI's global `--max-memory`) replaces both.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::{Error, Result};

/// 0 = not overridden.
static OVERRIDE: AtomicU64 = AtomicU64::new(0);
static DETECTED: OnceLock<u64> = OnceLock::new();

/// Replaces the detected limit (bytes; 0 restores detection).
pub fn set_max_memory(bytes: u64) {
    OVERRIDE.store(bytes, Ordering::Relaxed);
}

/// Bytes the process may still allocate: the override if set, else the detected limit (read once
/// per process: sizes are checked up front, not while the work runs).
pub fn available_memory() -> u64 {
    match OVERRIDE.load(Ordering::Relaxed) {
        0 => *DETECTED.get_or_init(detect),
        b => b,
    }
}

fn read_u64(path: &str) -> Option<u64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// The cgroup (v2, then v1) headroom, if the process runs under a memory limit.
fn cgroup_headroom() -> Option<u64> {
    // v2: the process's own cgroup, from /proc/self/cgroup ("0::/path").
    let cgroups = std::fs::read_to_string("/proc/self/cgroup").unwrap_or_default();
    let own = cgroups
        .lines()
        .find_map(|l| l.strip_prefix("0::").map(str::to_string));
    let mut dirs = Vec::new();
    if let Some(p) = own {
        dirs.push(format!("/sys/fs/cgroup{}", p.trim_end_matches('/')));
    }
    dirs.push("/sys/fs/cgroup".to_string());
    for d in &dirs {
        if let Ok(max) = std::fs::read_to_string(format!("{d}/memory.max")) {
            let max = max.trim();
            if max == "max" {
                return None;
            }
            if let Ok(max) = max.parse::<u64>() {
                let cur = read_u64(&format!("{d}/memory.current")).unwrap_or(0);
                return Some(max.saturating_sub(cur));
            }
        }
    }
    // v1 ("N:memory:/path"); "unlimited" is a huge number, which min() below makes harmless.
    let own = cgroups.lines().find_map(|l| {
        l.split_once(":memory:")
            .map(|(_, p)| p.trim_end_matches('/').to_string())
    });
    let mut dirs = Vec::new();
    if let Some(p) = own {
        dirs.push(format!("/sys/fs/cgroup/memory{p}"));
    }
    dirs.push("/sys/fs/cgroup/memory".to_string());
    dirs.iter().find_map(|d| {
        let lim = read_u64(&format!("{d}/memory.limit_in_bytes"))?;
        let used = read_u64(&format!("{d}/memory.usage_in_bytes")).unwrap_or(0);
        Some(lim.saturating_sub(used))
    })
}

fn mem_available() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = s.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

fn detect() -> u64 {
    // The environment's say (tests, batch jobs) comes before detection.
    if let Some(b) = std::env::var("MBNS_MAX_MEMORY")
        .ok()
        .and_then(|v| parse_size(&v).ok())
    {
        return b;
    }
    match (cgroup_headroom(), mem_available()) {
        (Some(a), Some(b)) => a.min(b),
        (Some(a), None) | (None, Some(a)) => a,
        // Not Linux or no /proc: no known limit.
        (None, None) => u64::MAX,
    }
}

/// `bytes` for people: "17.6 GB", "512 MB", "3 KB".
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    if bytes == u64::MAX {
        "more than 18 EB".to_string()
    } else if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else if b >= 1e3 {
        format!("{:.0} KB", b / 1e3)
    } else {
        format!("{bytes} bytes")
    }
}

/// Parses a `--max-memory` value: bytes, or a number with K/M/G/T (powers of 1000) or
/// KiB/MiB/GiB/TiB.
pub fn parse_size(s: &str) -> Result<u64> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let mult: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kb" => 1e3,
        "m" | "mb" => 1e6,
        "g" | "gb" => 1e9,
        "t" | "tb" => 1e12,
        "kib" => 1024.0,
        "mib" => 1024.0 * 1024.0,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        "tib" => 1024.0 * 1024.0 * 1024.0 * 1024.0,
        u => {
            return Err(Error::invalid(
                "--max-memory",
                format!("unknown unit '{u}' in '{s}'"),
            ));
        }
    };
    let x: f64 = num
        .parse()
        .map_err(|_| Error::invalid("--max-memory", format!("'{s}' is not a size (e.g. 8G)")))?;
    let b = x * mult;
    if !b.is_finite() || b < 1.0 || b >= u64::MAX as f64 {
        return Err(Error::invalid("--max-memory", format!("'{s}' is out of range")));
    }
    Ok(b as u64)
}

/// The product of `factors` (user numbers and element sizes), or an error naming `what` when
/// it does not fit in 64 bits.
pub fn product(what: &str, factors: &[u64]) -> Result<u64> {
    factors
        .iter()
        .try_fold(1u64, |acc, &f| acc.checked_mul(f))
        .ok_or_else(|| Error::invalid(what, format!("{} overflows: the size is absurd", show(factors))))
}

fn show(factors: &[u64]) -> String {
    factors.iter().map(u64::to_string).collect::<Vec<_>>().join(" × ")
}

/// Sum of byte estimates, saturating (an overflowed sum is refused by [`check`] anyway).
pub fn sum(parts: &[u64]) -> u64 {
    parts.iter().fold(0u64, |a, &b| a.saturating_add(b))
}

/// Refuses an allocation of about `bytes` for `what` (a key or file) if it exceeds the memory
/// available to the process.
pub fn check(what: &str, bytes: u64) -> Result<()> {
    let avail = available_memory();
    if bytes > avail {
        return Err(Error::invalid(
            what,
            format!(
                "would need {} of memory, more than the {} available (--max-memory to change)",
                human(bytes),
                human(avail)
            ),
        ));
    }
    Ok(())
}

/// [`product`] of `factors` then [`check`]: the bytes of `factors` multiplied together.
pub fn check_product(what: &str, factors: &[u64]) -> Result<u64> {
    let b = product(what, factors)?;
    check(what, b)?;
    Ok(b)
}

/// `n` as `usize` (a u64 byte or element count already checked against memory).
pub fn to_usize(what: &str, n: u64) -> Result<usize> {
    usize::try_from(n)
        .map_err(|_| Error::invalid(what, format!("{n} does not fit this machine's address space")))
}

/// Reads a whole input file, refusing devices (`/dev/zero` would never end) and anything larger
/// than the memory available; pipes and FIFOs are read up to that bound.
pub fn read_file(path: &std::path::Path) -> Result<Vec<u8>> {
    use std::io::Read;
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let meta = file.metadata().map_err(|e| Error::io(path, e))?;
    let ft = meta.file_type();
    if ft.is_dir() {
        return Err(Error::bad_file(path, "is a directory, not a file"));
    }
    let regular = ft.is_file();
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_char_device() || ft.is_block_device() || ft.is_socket() {
            return Err(Error::bad_file(path, "is a device or socket, not a file"));
        }
    }
    let what = path.display().to_string();
    let cap = if regular {
        check(&what, meta.len())?;
        meta.len()
    } else {
        available_memory()
    };
    let mut buf = Vec::with_capacity(to_usize(&what, if regular { cap } else { 0 })?);
    file.take(cap.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(|e| Error::io(path, e))?;
    if buf.len() as u64 > cap {
        return Err(Error::bad_file(
            path,
            format!(
                "larger than the {} of memory available (--max-memory to change)",
                human(cap)
            ),
        ));
    }
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detected_memory_is_positive_and_checks_refuse_absurd_sizes() {
        assert!(available_memory() > 0);
        let e = check_product("batch_size", &[u64::MAX / 2, 8])
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("batch_size:") && e.contains("overflows"), "{e}");
        let e = check("hidden", 1 << 62).unwrap_err().to_string();
        assert!(e.starts_with("hidden:") && e.contains("of memory"), "{e}");
        assert!(check("x", 1024).is_ok());
    }

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("8G").unwrap(), 8_000_000_000);
        assert_eq!(parse_size("1GiB").unwrap(), 1 << 30);
        assert_eq!(parse_size("512 MB").unwrap(), 512_000_000);
        assert_eq!(parse_size("1000").unwrap(), 1000);
        assert!(parse_size("lots").is_err());
        assert!(parse_size("8Q").is_err());
        assert!(parse_size("0").is_err());
        assert_eq!(human(17_600_000_000), "17.6 GB");
    }
}
