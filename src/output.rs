//! Output folders and files, below the commands (which use it; it uses none of them).
//!
//! - [`OutDir::open`] checks `--out` before any work: a path that is a file is refused
//!   with a message saying so; a folder another `gfems` is writing to (it holds an
//!   exclusive lock on the folder, released when that process ends, even by a kill) is
//!   refused; a folder holding another command's outputs (its marker file [`MARKER`]) is
//!   refused unless `--force`.
//! - Files are written atomically ([`write_atomic`]: a `*.partial` file beside the
//!   target, renamed into place); the `*.partial` is removed on every failure.
//! - A folder this process created and left empty (an early failure) is removed when the
//!   [`OutDir`] is dropped.
//! - [`printable`] escapes the non-printable characters of a message, so that a binary
//!   input file cannot write raw bytes (NUL, escape sequences) to the terminal.

use anyhow::{bail, Context, Result};
use std::cell::Cell;
use std::io::Write;
use std::path::{Component, Path, PathBuf};

/// File in an output folder naming the command whose outputs it holds.
pub const MARKER: &str = ".gfems-outputs";

/// An output folder, locked for this process.
#[derive(Debug)]
pub struct OutDir {
    path: PathBuf,
    command: &'static str,
    /// The topmost folder this process created for `path` (it removes them again,
    /// `path` up to it, if they stay empty).
    created: Option<PathBuf>,
    /// The marker is written (with the first output).
    claimed: Cell<bool>,
    /// The folder opened and locked (`flock`, exclusive); the lock ends with the file.
    lock: std::fs::File,
}

impl OutDir {
    /// Opens (creating if missing) and locks the output folder `path` of `command`
    /// (`plan`, `run`, ...). `force`: take over a folder of another command's outputs.
    pub fn open(path: &Path, command: &'static str, force: bool) -> Result<Self> {
        let shown = display_path(path);
        if path.exists() && !path.is_dir() {
            bail!(
                "--out {shown} is a file, not a folder: give a folder path (it is created if missing), or move the file away"
            );
        }
        let created = path
            .ancestors()
            .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
            .last()
            .map(Path::to_path_buf);
        std::fs::create_dir_all(path).map_err(|e| {
            anyhow::anyhow!(
                "--out {shown}: cannot create the output folder ({e}); is a part of the path a file?"
            )
        })?;
        let lock = std::fs::File::open(path)
            .with_context(|| format!("--out {shown}: cannot open the output folder"))?;
        let dir = Self {
            path: path.to_path_buf(),
            command,
            created,
            claimed: Cell::new(false),
            lock,
        };
        match dir.lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => bail!(
                "--out {shown}: another gfems is writing to this folder now; wait for it to end or give another --out"
            ),
            Err(std::fs::TryLockError::Error(e)) => {
                bail!("--out {shown}: cannot lock the output folder: {e}")
            }
        }
        if let Ok(prev) = std::fs::read_to_string(path.join(MARKER)) {
            let prev = prev.trim();
            if prev != command && !force {
                bail!(
                    "--out {shown} holds the outputs of `gfems {}`; give another --out, or add --force to write `gfems {command}`'s outputs there",
                    printable(prev)
                );
            }
        }
        Ok(dir)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `name` in the folder.
    pub fn join(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Marks the folder as this command's (before its first output is written).
    pub fn claim(&self) -> Result<()> {
        if !self.claimed.get() {
            write_atomic(&self.join(MARKER), &format!("{}\n", self.command))?;
            self.claimed.set(true);
        }
        Ok(())
    }

    /// Writes `name` in the folder atomically.
    pub fn write(&self, name: &str, text: &str) -> Result<()> {
        self.claim()?;
        write_atomic(&self.join(name), text)
    }

    /// The last line of a command: its main output file, then the others written.
    pub fn wrote(&self, main: &str, others: &[&str]) -> String {
        let mut s = format!("wrote {}", display_path(&self.join(main)));
        if !others.is_empty() {
            s.push_str(&format!(" (also {} in the same folder)", others.join(", ")));
        }
        s
    }
}

impl Drop for OutDir {
    fn drop(&mut self) {
        // `remove_dir` removes only an empty folder: outputs and journals stay.
        if let (Some(top), false) = (&self.created, self.claimed.get()) {
            for dir in self.path.ancestors() {
                if std::fs::remove_dir(dir).is_err() || dir == top.as_path() {
                    break;
                }
            }
        }
    }
}

/// Writes `text` to `path` atomically: a `*.partial` file beside it, synced, renamed
/// into place. On any failure the `*.partial` file is removed.
pub fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = PathBuf::from(tmp);
    let shown = display_path(path);
    if path.is_dir() {
        bail!("cannot write {shown}: a folder of that name is in the way; move it away");
    }
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_data()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        bail!("cannot write {shown}: {e}");
    }
    Ok(())
}

/// A path as shown in messages: `a/../b` collapsed lexically (`scenarios/../profiles/x`
/// is shown as `profiles/x`), non-printable characters escaped.
pub fn display_path(p: &Path) -> String {
    let mut out: Vec<Component<'_>> = Vec::new();
    for c in p.components() {
        match c {
            Component::CurDir if !out.is_empty() => {}
            Component::ParentDir if matches!(out.last(), Some(Component::Normal(_))) => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    let clean: PathBuf = out.iter().collect();
    let text = clean.display().to_string();
    printable(if text.is_empty() { "." } else { &text })
}

/// `s` with every control character but newline and tab escaped (`\0`, `\x1b`, `\u{85}`),
/// for messages that quote input files.
pub fn printable(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\n' | '\t' => o.push(c),
            '\0' => o.push_str("\\0"),
            c if (c as u32) < 0x80 && c.is_control() => {
                o.push_str(&format!("\\x{:02x}", c as u32));
            }
            c if c.is_control() => o.push_str(&format!("\\u{{{:x}}}", c as u32)),
            c => o.push(c),
        }
    }
    o
}

/// Writes a command's report to stdout. A closed pipe (`gfems ... | head`) ends the
/// output quietly instead of panicking as `println!` would.
pub fn emit_stdout(text: &str) -> Result<()> {
    let mut so = std::io::stdout().lock();
    match so.write_all(text.as_bytes()).and_then(|()| so.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// `println!` that ends quietly on a closed pipe (see [`emit_stdout`]).
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        let mut line = format!($($arg)*);
        line.push('\n');
        let _ = $crate::output::emit_stdout(&line);
    }};
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_path_collapses_parent_components() {
        assert_eq!(
            display_path(Path::new("scenarios/../profiles/load.csv")),
            "profiles/load.csv"
        );
        assert_eq!(display_path(Path::new("/a/b/../../c/./d.csv")), "/c/d.csv");
        // A leading `..` has nothing to cancel.
        assert_eq!(display_path(Path::new("../x/../y")), "../y");
        assert_eq!(display_path(Path::new("a/..")), ".");
    }

    #[test]
    fn printable_escapes_control_bytes() {
        assert_eq!(printable("a\0b\x1b[31mc\u{7f}"), "a\\0b\\x1b[31mc\\x7f");
        assert_eq!(printable("line 1\n\tline 2 µ"), "line 1\n\tline 2 µ");
        assert_eq!(printable("\u{85}"), "\\u{85}");
    }

    #[test]
    fn failed_write_leaves_no_partial() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("plan.csv");
        std::fs::create_dir(&target).unwrap();
        let e = write_atomic(&target, "x").unwrap_err().to_string();
        assert!(e.contains("a folder of that name is in the way"), "{e}");
        let missing = d.path().join("no/such/dir/plan.csv");
        assert!(write_atomic(&missing, "x").is_err());
        let names: Vec<String> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["plan.csv".to_string()]);
    }

    #[test]
    fn out_dir_lock_marker_and_cleanup() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("o");
        {
            let nested = d.path().join("x/y/z");
            drop(OutDir::open(&nested, "run", false).unwrap());
            assert!(!d.path().join("x").exists());
            let a = OutDir::open(&p, "run", false).unwrap();
            let e = OutDir::open(&p, "run", false).unwrap_err().to_string();
            assert!(e.contains("another gfems is writing"), "{e}");
            drop(a);
        }
        // Created, nothing written: removed again.
        assert!(!p.exists());
        let a = OutDir::open(&p, "run", false).unwrap();
        a.write("x.csv", "1\n").unwrap();
        drop(a);
        assert_eq!(std::fs::read_to_string(p.join(MARKER)).unwrap(), "run\n");
        let e = OutDir::open(&p, "plan", false).unwrap_err().to_string();
        assert!(e.contains("holds the outputs of `gfems run`"), "{e}");
        assert!(OutDir::open(&p, "plan", true).is_ok());
        let f = d.path().join("file");
        std::fs::write(&f, "").unwrap();
        let e = OutDir::open(&f, "run", false).unwrap_err().to_string();
        assert!(e.contains("is a file, not a folder"), "{e}");
    }
}
