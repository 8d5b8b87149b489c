//! Helpers shared by the end-to-end tests of the binary; each module uses some of them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary, run from the source tree.
pub fn gfems() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gfems"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// A shipped scenario file.
pub fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name)
}

/// stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The shortest EMT run that writes every `gfems simulate` output (PCC plant, one
/// scheme, 0.1 s: a few tens of milliseconds) into `out`.
pub fn simulate(out: &Path) -> Command {
    let mut c = gfems();
    c.args([
        "simulate",
        "--scenario",
        "scenarios/default.toml",
        "--network",
        "pcc",
        "--control",
        "srf",
        "--duration",
        "0.1",
        "--step-at",
        "0.05",
        "--out",
    ])
    .arg(out);
    c
}

/// Runs `c`, asserts exit code 2 (an error found before any work), returns stderr.
pub fn refused(c: &mut Command) -> String {
    let o = c.output().unwrap();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    e
}

/// Runs `c` with its stdout closed before it writes (`gfems ... | head -1`: the reader
/// went away) and asserts it ends with success and no panic.
pub fn into_closed_pipe(c: &mut Command) -> Output {
    let mut child = c
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let e = stderr(&o);
    assert!(!e.contains("panicked"), "{e}");
    assert!(o.status.success(), "{e}");
    o
}
