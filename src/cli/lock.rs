//! One writer per run folder: `mbns run` and `mbns run --resume` hold an advisory lock (`flock`)
//! on `DIR/.lock` for as long as they run. A second writer stops at once, naming the holder's pid.
//! (Sweep cells are not locked this way: shards of one sweep write disjoint cells concurrently.)
//!
//! Holding the lock also makes the folder's leftovers safe to remove: `.mbns-*.tmp` files of an
//! interrupted atomic write and `checkpoints/.partial-*` folders of an interrupted checkpoint.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::Path;

use anyhow::{Context, Result, bail};

/// The lock file's name inside a run folder.
pub const LOCK_FILE: &str = ".lock";

/// Creates `dir` if needed and locks it; the lock lasts as long as the returned file is open.
pub fn lock_run_dir(dir: &Path) -> Result<File> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(LOCK_FILE);
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    match f.try_lock() {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            let mut pid = String::new();
            let _ = f.read_to_string(&mut pid);
            let pid = pid.trim();
            bail!(
                "{}: in use by another mbns (pid {}); wait for it to finish or stop it",
                dir.display(),
                if pid.is_empty() { "unknown" } else { pid }
            );
        }
        Err(TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("locking {}", path.display()));
        }
    }
    f.set_len(0)
        .and_then(|_| f.rewind())
        .and_then(|_| writeln!(f, "{}", std::process::id()))
        .and_then(|_| f.flush())
        .with_context(|| format!("writing {}", path.display()))?;
    remove_leftovers(dir);
    Ok(f)
}

/// Removes what interrupted writes left in a locked run folder (best effort: a leftover that
/// cannot be removed is harmless, new writes use fresh names).
fn remove_leftovers(dir: &Path) {
    fn walk(d: &Path, depth: usize) {
        let Ok(entries) = std::fs::read_dir(d) else {
            return;
        };
        for e in entries.flatten() {
            let name = e.file_name();
            let name = name.to_string_lossy();
            let path = e.path();
            let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
            if name.starts_with(".partial-") && is_dir {
                let _ = std::fs::remove_dir_all(&path);
            } else if name.starts_with(".mbns-") && name.ends_with(".tmp") && !is_dir {
                let _ = std::fs::remove_file(&path);
            } else if is_dir && depth > 0 {
                walk(&path, depth - 1);
            }
        }
    }
    walk(dir, 3);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_with_the_holders_pid_and_leftovers_go() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("run");
        std::fs::create_dir_all(d.join("checkpoints/.partial-7")).unwrap();
        std::fs::write(d.join("checkpoints/.partial-7/data.npz"), b"x").unwrap();
        std::fs::write(d.join(".mbns-abc.tmp"), b"x").unwrap();
        std::fs::write(d.join("keep.json"), b"{}").unwrap();
        let held = lock_run_dir(&d).unwrap();
        assert!(!d.join("checkpoints/.partial-7").exists() && !d.join(".mbns-abc.tmp").exists());
        assert!(d.join("keep.json").exists());
        let e = lock_run_dir(&d).unwrap_err().to_string();
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(held);
        lock_run_dir(&d).unwrap();
    }
}
