//! An on-disk cache of figures derived from a plant alone, so that a plant's sweep runs
//! once and not at every plan: the PUF limit of [`crate::day_ahead::puf_limit`] takes a
//! sweep of 720 curves (about 2 s on two cores), the plan itself well under that.
//!
//! An entry is keyed by everything the figure depends on (the caller's description of
//! the plant, in full) and by this program's own build (the executable's size and
//! modification time), so a changed feeder, plant, setting or program computes it anew;
//! a corrupt or foreign entry is computed anew too. Entries are written atomically
//! (temporary file, then rename), so concurrent runs see a whole entry or none.
//!
//! Where: `$GFEMS_CACHE_DIR`, else `$XDG_CACHE_HOME/gfems`, else `$HOME/.cache/gfems`;
//! `GFEMS_CACHE=off` turns it off. Without a usable folder the figure is computed every
//! time, as without a cache.
//!
//! ```
//! let dir = std::env::temp_dir().join(format!("gfems-cache-doc-{}", std::process::id()));
//! let cache = ems::cache::Cache::at(&dir);
//! let mut calls = 0;
//! let mut f = || -> Result<f64, String> { calls += 1; Ok(0.282) };
//! assert_eq!(cache.f64_or("puf", "plant description", &mut f).unwrap(), 0.282);
//! assert_eq!(cache.f64_or("puf", "plant description", &mut f).unwrap(), 0.282);
//! assert_eq!(calls, 1); // the second call read the entry
//! std::fs::remove_dir_all(&dir).ok();
//! ```

use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};

/// A cache folder (or none: every figure computed).
#[derive(Debug, Clone)]
pub struct Cache {
    dir: Option<PathBuf>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Entry {
    /// The key's check hash (a second hash of the key, against collisions and foreign
    /// files).
    check: String,
    /// The figure.
    value: f64,
}

impl Cache {
    /// The user's cache (module doc), or none.
    pub fn user() -> Self {
        let env = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
        if std::env::var("GFEMS_CACHE").is_ok_and(|v| v.eq_ignore_ascii_case("off")) {
            return Self { dir: None };
        }
        let dir = env("GFEMS_CACHE_DIR")
            .map(PathBuf::from)
            .or_else(|| env("XDG_CACHE_HOME").map(|d| PathBuf::from(d).join("gfems")))
            .or_else(|| env("HOME").map(|d| PathBuf::from(d).join(".cache").join("gfems")));
        Self { dir }
    }

    /// A cache in `dir`.
    pub fn at(dir: &Path) -> Self {
        Self {
            dir: Some(dir.to_path_buf()),
        }
    }

    /// The figure `kind` of the plant `key` describes: the stored one, else `compute`'s
    /// (stored for next time when it succeeds).
    pub fn f64_or<E>(
        &self,
        kind: &str,
        key: &str,
        compute: &mut dyn FnMut() -> Result<f64, E>,
    ) -> Result<f64, E> {
        let Some((path, check)) = self.entry_path(kind, key) else {
            return compute();
        };
        if let Some(v) = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<Entry>(&b).ok())
            .filter(|e| e.check == check && e.value.is_finite())
        {
            return Ok(v.value);
        }
        let value = compute()?;
        if value.is_finite() {
            // A cache that cannot be written is no cache; the figure stands.
            let _ = write_atomic(&path, &Entry { check, value });
        }
        Ok(value)
    }

    fn entry_path(&self, kind: &str, key: &str) -> Option<(PathBuf, String)> {
        let dir = self.dir.as_ref()?;
        let build = build_identity()?;
        let hash = |salt: &str| {
            let mut h = std::collections::hash_map::DefaultHasher::new();
            salt.hash(&mut h);
            kind.hash(&mut h);
            build.hash(&mut h);
            key.hash(&mut h);
            h.finish()
        };
        Some((
            dir.join(format!("{kind}-{:016x}.json", hash("name"))),
            format!("{:016x}", hash("check")),
        ))
    }
}

/// This program's build: the executable's size and modification time.
fn build_identity() -> Option<String> {
    let exe = std::env::current_exe().ok()?;
    let meta = std::fs::metadata(exe).ok()?;
    let t = meta
        .modified()
        .ok()?
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?;
    Some(format!("{}:{}", meta.len(), t.as_nanos()))
}

fn write_atomic(path: &Path, e: &Entry) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    // One temporary name per writer (process and call), so that two threads writing
    // the same key never share a half-written file; the rename is atomic.
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(
        ".{}.{}.{n}.tmp",
        path.file_name().and_then(|n| n.to_str()).unwrap_or("entry"),
        std::process::id()
    ));
    std::fs::write(&tmp, serde_json::to_vec(e).map_err(std::io::Error::other)?)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("gfems-cache-{name}-{}", std::process::id()))
    }

    #[test]
    fn another_key_or_a_corrupt_entry_computes_anew() {
        let d = dir("keys");
        let c = Cache::at(&d);
        let mut n = 0;
        let f = |v: f64| move || -> Result<f64, ()> { Ok(v) };
        assert_eq!(c.f64_or("puf", "a", &mut f(1.0)).unwrap(), 1.0);
        assert_eq!(c.f64_or("puf", "b", &mut f(2.0)).unwrap(), 2.0);
        assert_eq!(c.f64_or("puf", "a", &mut f(9.0)).unwrap(), 1.0);
        // Corrupt every entry: each is computed anew.
        for e in std::fs::read_dir(&d).unwrap() {
            std::fs::write(e.unwrap().path(), b"{not json").unwrap();
            n += 1;
        }
        assert_eq!(n, 2);
        assert_eq!(c.f64_or("puf", "a", &mut f(3.0)).unwrap(), 3.0);
        // A failed computation stores nothing and passes its error on.
        let mut err = || -> Result<f64, &str> { Err("sweep failed") };
        assert_eq!(c.f64_or("puf", "z", &mut err), Err("sweep failed"));
        assert_eq!(c.f64_or("puf", "z", &mut f(4.0)).unwrap(), 4.0);
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn no_folder_computes_every_time() {
        let c = Cache { dir: None };
        let mut calls = 0;
        let mut f = || -> Result<f64, ()> {
            calls += 1;
            Ok(0.5)
        };
        c.f64_or("puf", "k", &mut f).unwrap();
        c.f64_or("puf", "k", &mut f).unwrap();
        assert_eq!(calls, 2);
    }
}
