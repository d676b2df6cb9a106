//! Run directories: everything a training run produces, written so that an interrupted or
//! failed run never looks complete.
//!
//! Files are written into a hidden sibling `runs/.<name>.partial-<pid>/`; `summary.json` is
//! written last, and only then is the directory renamed to `runs/<name>/` (replacing an older
//! run of the same name). An interruption leaves the hidden directory with an `INCOMPLETE`
//! file saying why; [`interrupted_runs`] lists such leftovers and [`require_complete`] refuses
//! them.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

/// The file whose presence marks a complete run.
pub const SUMMARY_FILE: &str = "summary.json";
/// The file left in an abandoned run directory.
pub const INCOMPLETE_FILE: &str = "INCOMPLETE";
const PARTIAL_TAG: &str = ".partial-";

/// A run directory being written.
pub struct RunWriter {
    final_dir: PathBuf,
    temp_dir: PathBuf,
    finished: bool,
}

impl RunWriter {
    /// Starts writing run `name` under `root` (created if missing).
    pub fn create(root: &Path, name: &str) -> Result<RunWriter> {
        ensure!(!name.is_empty() && !name.starts_with('.') && !name.contains(['/', '\\']), "invalid run name `{name}`");
        fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
        let temp_dir = root.join(format!(".{name}{PARTIAL_TAG}{}", std::process::id()));
        if temp_dir.exists() {
            fs::remove_dir_all(&temp_dir).with_context(|| format!("clearing {}", temp_dir.display()))?;
        }
        fs::create_dir(&temp_dir).with_context(|| format!("creating {}", temp_dir.display()))?;
        Ok(RunWriter { final_dir: root.join(name), temp_dir, finished: false })
    }

    /// Where the run will be once finished.
    pub fn final_dir(&self) -> &Path {
        &self.final_dir
    }

    /// The directory being written.
    pub fn temp_dir(&self) -> &Path {
        &self.temp_dir
    }

    /// Writes one file of the run.
    pub fn write(&self, file: &str, bytes: &[u8]) -> Result<()> {
        ensure!(file != SUMMARY_FILE, "the summary is written by finish()");
        write_file(&self.temp_dir.join(file), bytes)
    }

    /// Writes the summary and moves the run into place.
    pub fn finish(mut self, summary_json: &[u8]) -> Result<PathBuf> {
        write_file(&self.temp_dir.join(SUMMARY_FILE), summary_json)?;
        if self.final_dir.exists() {
            let old = self.temp_dir.with_extension("old");
            fs::rename(&self.final_dir, &old).with_context(|| format!("moving aside {}", self.final_dir.display()))?;
            fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
        }
        fs::rename(&self.temp_dir, &self.final_dir)
            .with_context(|| format!("moving {} into place", self.temp_dir.display()))?;
        self.finished = true;
        Ok(self.final_dir.clone())
    }

    /// Leaves the partial directory with a note saying why it is incomplete.
    pub fn abandon(mut self, reason: &str) -> PathBuf {
        self.finished = true;
        // Best effort: the directory is already unmistakably partial by its name.
        let _ = write_file(&self.temp_dir.join(INCOMPLETE_FILE), reason.as_bytes());
        self.temp_dir.clone()
    }
}

impl Drop for RunWriter {
    fn drop(&mut self) {
        if !self.finished {
            let _ = write_file(&self.temp_dir.join(INCOMPLETE_FILE), b"the run stopped before it finished\n");
        }
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory (created
/// if missing), flushed, then renamed over the target, so a reader never sees a
/// half-written file. The temporary file is removed if anything fails.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let name = path.file_name().with_context(|| format!("{} has no file name", path.display()))?;
    let tmp = dir.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    let result = (|| -> Result<()> {
        let mut f = fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes).with_context(|| format!("writing {}", tmp.display()))?;
        f.sync_all().with_context(|| format!("syncing {}", tmp.display()))?;
        fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Partial run directories left under `root` by interrupted or failed runs.
pub fn interrupted_runs(root: &Path) -> Vec<PathBuf> {
    let Ok(entries) = fs::read_dir(root) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with('.') && n.contains(PARTIAL_TAG))
        })
        .collect();
    found.sort();
    found
}

/// Fails unless `dir` is a finished run directory.
pub fn require_complete(dir: &Path) -> Result<()> {
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if name.contains(PARTIAL_TAG) || dir.join(INCOMPLETE_FILE).exists() {
        let why = fs::read_to_string(dir.join(INCOMPLETE_FILE)).unwrap_or_default();
        bail!("{} is an incomplete run ({})", dir.display(), why.trim());
    }
    ensure!(dir.join(SUMMARY_FILE).is_file(), "{} is not a finished run (no {SUMMARY_FILE})", dir.display());
    Ok(())
}
