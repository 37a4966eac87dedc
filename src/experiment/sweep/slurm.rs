//! `--emit-slurm`: a Slurm array script running the shards of a sweep.

use std::path::Path;

/// Quotes `s` for a POSIX shell (single quotes; embedded quotes closed, escaped and reopened).
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Writes a Slurm array script for `shards` shards of the sweep `config` into `out`.
///
/// The script names the `mbns` binary by its path (`binary`), so it runs as emitted on a cluster
/// whose job environment does not have `mbns` on its `PATH`; `sets` are the `--set key=value`
/// overrides the sweep was emitted with, passed on to every task.
pub fn slurm_script(binary: &Path, config: &Path, out_dir: &Path, shards: usize, sets: &[String]) -> String {
    let bin = shell_quote(&binary.display().to_string());
    let set: String = sets
        .iter()
        .map(|kv| format!(" --set {}", shell_quote(kv)))
        .collect();
    let cfg = shell_quote(&config.display().to_string());
    let out_q = shell_quote(&out_dir.display().to_string());
    let out = out_dir.display();
    format!(
        "#!/bin/bash\n\
         #SBATCH --job-name=mbns-sweep\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=2\n\
         #SBATCH --time=24:00:00\n\
         #SBATCH --output={out}/slurm-%A_%a.out\n\
         # Each array task runs every {shards}-th cell; finished cells are skipped on resubmission.\n\
         set -euo pipefail\n\
         export RAYON_NUM_THREADS=${{SLURM_CPUS_PER_TASK:-2}}\n\
         MBNS={bin}\n\
         \"$MBNS\" sweep {cfg} --out {out_q}{set} --shard \"${{SLURM_ARRAY_TASK_ID}}/{shards}\" --quiet\n\
         # When every task has finished: {bin} report {out_q}\n",
        last = shards - 1,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slurm_script_names_its_binary_and_quotes_paths() {
        let t = slurm_script(
            Path::new("/opt/it's/mbns"),
            Path::new("/a b/s.toml"),
            Path::new("/o"),
            3,
            &[],
        );
        assert!(t.contains("MBNS='/opt/it'\\''s/mbns'\n"), "{t}");
        assert!(
            t.contains("\"$MBNS\" sweep '/a b/s.toml' --out '/o' --shard \"${SLURM_ARRAY_TASK_ID}/3\""),
            "{t}"
        );
        assert!(t.contains("#SBATCH --array=0-2\n"), "{t}");
        let t = slurm_script(
            Path::new("/m"),
            Path::new("/s.toml"),
            Path::new("/o"),
            2,
            &["sweep.repetitions=1".into(), "ns.mu=3".into()],
        );
        assert!(
            t.contains("--out '/o' --set 'sweep.repetitions=1' --set 'ns.mu=3' --shard"),
            "{t}"
        );
    }
}
