//! The command-line interface: a thin clap layer over the library. (being written)

/// Runs the CLI and returns the process exit code.
pub fn main() -> i32 {
    0
}
