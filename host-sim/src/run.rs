//! Run directories: everything a training run produces, written so that an interrupted or
//! failed run never looks complete.
//!
//! Files are written into a hidden sibling `runs/.<name>.partial-<pid>/`; `summary.json` is
//! written last, and only then is the directory renamed to `runs/<name>/`. An older run of the
//! same name is first moved aside to `runs/.<name>.partial-<pid>.old/` and deleted once the
//! new one is in place. An interruption leaves the hidden directory with an `INCOMPLETE`
//! file saying why (or, if the process was killed, without one, but named after a process
//! that no longer runs); [`interrupted_runs`] lists such leftovers, never the directory of a
//! run still in progress, and [`require_complete`] refuses them.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

/// The file whose presence marks a complete run.
pub const SUMMARY_FILE: &str = "summary.json";
/// Every file a finished run directory holds, in the order `train` lists them.
pub const RUN_FILES: [&str; 9] = [
    "curve.csv",
    "curve.svg",
    "policy.svg",
    SUMMARY_FILE,
    "model.gptd",
    "model-f64.gptd",
    "test-states.json",
    "task.toml",
    "episodes.csv",
];
/// The file left in an abandoned run directory.
pub const INCOMPLETE_FILE: &str = "INCOMPLETE";
const PARTIAL_TAG: &str = ".partial-";
/// The longest run name, in bytes.
pub const MAX_NAME_BYTES: usize = 200;
const OLD_SUFFIX: &str = ".old";

/// Checks that `name` can name a run directory (not empty, not hidden, no path separators,
/// no control characters such as a newline, and no invisible or text-direction characters,
/// which would make listings and reports lie).
pub fn check_name(name: &str) -> Result<()> {
    check_plain_name("run name", name)
}

/// [`check_name`]'s rules for any name that becomes part of a run directory's name (a task's
/// name starts the default run names), refused as an invalid `what`.
pub fn check_plain_name(what: &str, name: &str) -> Result<()> {
    ensure!(
        !name.is_empty()
            && !name.starts_with('.')
            && name.trim() == name
            && !name.contains(['/', '\\'])
            && !name.chars().any(|c| c.is_control() || is_invisible_or_reordering(c)),
        "invalid {what} {name:?}: a {what} is a plain file name (not empty, not starting with `.`, without \
         `/`, `\\`, control, invisible or text-direction characters, or spaces at either end)"
    );
    // The partial directory's name adds up to 24 bytes (`.`, the tag, a PID, `.old`), and
    // file systems stop at 255.
    ensure!(name.len() <= MAX_NAME_BYTES, "invalid {what}: {} bytes long, at most {MAX_NAME_BYTES}", name.len());
    ensure!(
        !name.contains(PARTIAL_TAG),
        "invalid {what} {name:?}: `{PARTIAL_TAG}` marks the directories of unfinished runs"
    );
    Ok(())
}

/// The Unicode characters that reorder the text around them (the bidirectional marks,
/// embeddings, overrides and isolates), that break lines without being control characters
/// (U+2028, U+2029), or that show nothing on their own and can make a name look blank or
/// like another (the zero-width space, soft hyphen, word joiner and invisible operators,
/// Hangul fillers, the byte-order mark and the tag characters). Not the zero-width
/// (non-)joiners U+200C/U+200D, which Persian, Indic scripts and emoji sequences need.
fn is_invisible_or_reordering(c: char) -> bool {
    matches!(
        c,
        '\u{00AD}'
            | '\u{061C}'
            | '\u{115F}'
            | '\u{1160}'
            | '\u{200B}'
            | '\u{200E}'
            | '\u{200F}'
            | '\u{2028}'..='\u{202E}'
            | '\u{2060}'..='\u{2064}'
            | '\u{2066}'..='\u{2069}'
            | '\u{3164}'
            | '\u{FEFF}'
            | '\u{FFA0}'
            | '\u{E0000}'..='\u{E007F}'
    )
}

/// Refuses an output directory `dir` (named `what` in the message, e.g. `--out`) where
/// something other than a directory stands; an absent one is fine (it is made later). An
/// entry that cannot be looked at is an error, not taken for an absent one.
pub fn check_output_dir(what: &str, dir: &Path) -> Result<()> {
    let exists = dir.try_exists().with_context(|| format!("looking for {what} {}", dir.display()))?;
    ensure!(!exists || dir.is_dir(), "{what} {} exists and is not a directory", dir.display());
    Ok(())
}

/// The process id in a partial directory's name (`.<name>.partial-<pid>[.old]`).
fn owner_pid(dir_name: &str) -> Option<u32> {
    let rest = &dir_name[dir_name.rfind(PARTIAL_TAG)? + PARTIAL_TAG.len()..];
    rest.strip_suffix(OLD_SUFFIX).unwrap_or(rest).parse().ok()
}

/// Whether process `pid` runs, where that can be told (Linux `/proc`); `None` elsewhere.
fn process_alive(pid: u32) -> Option<bool> {
    Path::new("/proc/self").exists().then(|| Path::new(&format!("/proc/{pid}")).exists())
}

/// True for a partial directory that no process is writing any more: it holds an
/// `INCOMPLETE` note, or its owner process has exited. A directory whose owner's liveness
/// cannot be told counts as in use.
fn abandoned(dir: &Path) -> bool {
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
    dir.join(INCOMPLETE_FILE).exists() || owner_pid(name).is_some_and(|pid| process_alive(pid) == Some(false))
}

/// A run directory being written.
pub struct RunWriter {
    final_dir: PathBuf,
    temp_dir: PathBuf,
    finished: bool,
}

impl RunWriter {
    /// Starts writing run `name` under `root` (created if missing).
    pub fn create(root: &Path, name: &str) -> Result<RunWriter> {
        check_name(name)?;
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
        // The PID in the name keeps two processes replacing the same run apart, and lets
        // `interrupted_runs` and later runs recognise a leftover once this process is gone.
        let mut old = self.temp_dir.clone().into_os_string();
        old.push(OLD_SUFFIX);
        let old = PathBuf::from(old);
        if old.exists() {
            // Left by an earlier process that had this PID: it is not in use.
            fs::remove_dir_all(&old).with_context(|| format!("clearing {}", old.display()))?;
        }
        let moved_aside = match fs::rename(&self.final_dir, &old) {
            Ok(()) => true,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(e) => return Err(e).with_context(|| format!("moving aside {}", self.final_dir.display())),
        };
        if let Err(e) = rename_into_place(&self.temp_dir, &self.final_dir) {
            // Put the previous complete run back rather than leave it stranded aside.
            if moved_aside {
                let _ = fs::rename(&old, &self.final_dir);
            }
            return Err(e).with_context(|| format!("moving {} into place", self.temp_dir.display()));
        }
        self.finished = true;
        // The new run is complete and in place: what follows is tidying up only.
        if moved_aside {
            let _ = fs::remove_dir_all(&old);
        }
        self.remove_stale_old_runs();
        Ok(self.final_dir.clone())
    }

    /// Removes `.<name>.partial-<pid>.old` directories of this run name whose process has
    /// exited (a crash between moving an old run aside and deleting it). Directories of live
    /// processes are left alone: they may be in the middle of their own replacement.
    fn remove_stale_old_runs(&self) {
        let (Some(root), Some(name)) = (self.final_dir.parent(), self.final_dir.file_name().and_then(|n| n.to_str()))
        else {
            return;
        };
        let prefix = format!(".{name}{PARTIAL_TAG}");
        for dir in fs::read_dir(root).into_iter().flatten().filter_map(|e| e.ok()).map(|e| e.path()) {
            let file = dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let stale = file.starts_with(&prefix)
                && file.ends_with(OLD_SUFFIX)
                && owner_pid(file).is_some_and(|pid| process_alive(pid) == Some(false));
            if stale {
                let _ = fs::remove_dir_all(&dir);
            }
        }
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

#[cfg(test)]
thread_local! {
    /// Makes the next [`rename_into_place`] on this thread fail, as a full disk or a lost
    /// mount would: the one failure of `finish` a test cannot otherwise provoke. Set only
    /// through [`FailNextRenameIntoPlace`].
    static FAIL_NEXT_RENAME_INTO_PLACE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Arms [`FAIL_NEXT_RENAME_INTO_PLACE`] while it lives: a test that stops before the rename
/// it meant to fail leaves the hook disarmed for whatever runs next on its thread.
#[cfg(test)]
struct FailNextRenameIntoPlace;

#[cfg(test)]
impl FailNextRenameIntoPlace {
    fn arm() -> Self {
        FAIL_NEXT_RENAME_INTO_PLACE.with(|fail| fail.set(true));
        Self
    }
}

#[cfg(test)]
impl Drop for FailNextRenameIntoPlace {
    fn drop(&mut self) {
        FAIL_NEXT_RENAME_INTO_PLACE.with(|fail| fail.set(false));
    }
}

/// The rename that makes a finished run visible under its name.
fn rename_into_place(from: &Path, to: &Path) -> std::io::Result<()> {
    #[cfg(test)]
    if FAIL_NEXT_RENAME_INTO_PLACE.with(|fail| fail.replace(false)) {
        return Err(std::io::Error::other("injected failure"));
    }
    fs::rename(from, to)
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory (created
/// if missing), flushed, then renamed over the target, so a reader never sees a
/// half-written file. The temporary file is removed if anything fails. A symbolic link is
/// followed: the file it points to is replaced and the link kept (rather than the link
/// replaced by a file). Missing directories are created for `path` as given, not for a
/// link's target. Only a regular file is replaced: a device, FIFO, socket or directory is
/// refused (the rename would put a file in its place: `/dev/null` among them, as root).
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    create_parent(path)?;
    let path = &replaceable(path)?;
    let tmp = stage(path, bytes)?;
    fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display())).inspect_err(
        |_| {
            let _ = fs::remove_file(&tmp);
        },
    )
}

/// The file an atomic write of `path` replaces: `path` with its symbolic links followed
/// ([`through_links`]), provided that it is missing or a regular file.
fn replaceable(path: &Path) -> Result<PathBuf> {
    // Following the links as the system does (not as `through_links` reads them) also sees
    // what a link names that is no path, such as /dev/stdout naming a pipe.
    if let Ok(meta) = fs::metadata(path)
        && !meta.is_file()
    {
        let kind = if meta.is_dir() { "a directory" } else { "not a regular file (a device, FIFO or socket)" };
        bail!("{} is {kind}: only a regular file is replaced by a write", path.display());
    }
    through_links(path)
}

/// The file that `path` names once its symbolic links (if any) are followed; it need not
/// exist. The rename of an atomic write would otherwise replace the link itself.
fn through_links(path: &Path) -> Result<PathBuf> {
    // As many links as Linux follows before it gives up (ELOOP).
    const MAX_LINKS: usize = 40;
    let mut current = path.to_path_buf();
    for _ in 0..MAX_LINKS {
        match fs::symlink_metadata(&current) {
            Ok(meta) if meta.file_type().is_symlink() => {
                let target = fs::read_link(&current).with_context(|| format!("reading link {}", current.display()))?;
                current = match current.parent() {
                    Some(dir) if target.is_relative() => dir.join(target),
                    _ => target,
                };
            }
            _ => return Ok(current),
        }
    }
    bail!("{}: more than {MAX_LINKS} symbolic links to follow", path.display())
}

/// The directory `path` is in (`.` for a bare file name).
pub(crate) fn parent_of(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Creates the directory `path` is in, if missing.
fn create_parent(path: &Path) -> Result<()> {
    let dir = parent_of(path);
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))
}

/// Whether two paths name one file however they are spelled (`a.svg`, `./a.svg`, an absolute
/// path, a symbolic link to it, even one whose target does not exist yet). The files need not
/// exist: their directories are compared resolved, with the file names.
pub(crate) fn same_file(a: &Path, b: &Path) -> bool {
    let resolved = |p: &Path| {
        let p = &through_links(p).ok()?;
        if let Ok(file) = fs::canonicalize(p) {
            return Some(file);
        }
        Some(fs::canonicalize(parent_of(p)).ok()?.join(p.file_name()?))
    };
    a == b || matches!((resolved(a), resolved(b)), (Some(x), Some(y)) if x == y)
}

/// Writes `bytes` beside `path` (whose directory exists) under a hidden temporary name and
/// syncs it; returns that name (removed again if the write fails).
fn stage(path: &Path, bytes: &[u8]) -> Result<PathBuf> {
    let dir = parent_of(path);
    let name = path.file_name().with_context(|| format!("{} has no file name", path.display()))?;
    let tmp = dir.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    let result = (|| -> Result<()> {
        let mut f = fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes).with_context(|| format!("writing {}", tmp.display()))?;
        f.sync_all().with_context(|| format!("syncing {}", tmp.display()))
    })();
    match result {
        Ok(()) => Ok(tmp),
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Writes a set of files that only make sense together (the firmware's embedded data): every
/// file is written and synced under a temporary name first, and only when all of them are
/// on disk are they renamed into place. A failure to write any of them (or a target that is
/// not a regular file, as [`write_file`] refuses) leaves the previous set as it was; a rename that fails after others
/// succeeded (which the checks before make unlikely) is reported with the files it had
/// already replaced.
pub fn write_files(files: &[(PathBuf, Vec<u8>)]) -> Result<()> {
    for (i, (path, _)) in files.iter().enumerate() {
        // Two names of one file (one through a link) would share a temporary name too.
        if let Some((other, _)) = files[..i].iter().find(|(other, _)| same_file(other, path)) {
            bail!("{} and {} name the same file", other.display(), path.display());
        }
        create_parent(path)?;
    }
    let files: Vec<(PathBuf, &[u8])> =
        files.iter().map(|(path, bytes)| Ok((replaceable(path)?, bytes.as_slice()))).collect::<Result<_>>()?;
    let discard = |staged: &[(PathBuf, &PathBuf)]| {
        for (tmp, _) in staged {
            let _ = fs::remove_file(tmp);
        }
    };
    let mut staged = Vec::with_capacity(files.len());
    for (path, bytes) in &files {
        match stage(path, bytes) {
            Ok(tmp) => staged.push((tmp, path)),
            Err(e) => {
                discard(&staged);
                return Err(e);
            }
        }
    }
    for (i, (tmp, path)) in staged.iter().enumerate() {
        if let Err(e) = fs::rename(tmp, path) {
            discard(&staged[i..]);
            let replaced: Vec<String> = staged[..i].iter().map(|(_, p)| p.display().to_string()).collect();
            bail!(
                "renaming {} to {}: {e}; already replaced: {}",
                tmp.display(),
                path.display(),
                if replaced.is_empty() { "none".to_string() } else { replaced.join(", ") }
            );
        }
    }
    Ok(())
}

/// Partial run directories left under `root` by interrupted or failed runs: those with an
/// `INCOMPLETE` note or whose owner process has exited. The directory of a run still in
/// progress (in this or another process) is not listed.
pub fn interrupted_runs(root: &Path) -> Vec<PathBuf> {
    let Ok(entries) = fs::read_dir(root) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    // A `.old` directory is a previous complete run moved aside, not a partial one.
                    n.starts_with('.') && n.contains(PARTIAL_TAG) && !n.ends_with(OLD_SUFFIX)
                })
                && abandoned(p)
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
        let why = match why.trim() {
            "" => String::new(),
            said => format!(" ({said})"),
        };
        bail!("{} is an incomplete run{why}", dir.display());
    }
    // try_exists, not exists: a directory that cannot be read is not reported as missing.
    if !dir.try_exists().with_context(|| format!("looking for the run directory {}", dir.display()))? {
        let cwd = std::env::current_dir().ok().filter(|_| dir.is_relative());
        let cwd = cwd.map(|d| format!(" (relative paths start at {})", d.display()));
        bail!("there is no run directory {}{}", dir.display(), cwd.unwrap_or_default());
    }
    ensure!(dir.join(SUMMARY_FILE).is_file(), "{} is not a finished run (no {SUMMARY_FILE})", dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A PID above Linux's maximum (2²²), so never a live process.
    const DEAD_PID: u32 = 4_194_305;

    #[test]
    fn run_names_are_plain_file_names() {
        check_name("fixed-zero-g-opi-seed1").unwrap();
        let long = "n".repeat(MAX_NAME_BYTES + 1);
        for bad in [
            "",
            ".hidden",
            "a/b",
            "a\\b",
            "a\nb",
            "tab\there",
            "..",
            "/abs",
            " ",
            " lead",
            "trail ",
            &long,
            "a.partial-1",
            "a\u{202E}b",
            "\u{2066}x",
            "x\u{200F}",
            "line\u{2028}break",
            "zero\u{200B}width",
            "\u{FEFF}bom",
            "\u{3164}",
            "soft\u{00AD}hyphen",
            "tag\u{E0041}",
        ] {
            let err = check_name(bad).unwrap_err().to_string();
            assert!(err.contains("invalid run name"), "{bad:?}: {err}");
        }
        check_name(&long[1..]).unwrap();
        // Ordinary names of other scripts, with the joiners they need, stay valid.
        for good in ["bras-pieuvre-ß-Ω", "نمی\u{200C}شود", "क्\u{200D}ष", "👩\u{200D}💻", "章鱼", "🐙"]
        {
            check_name(good).unwrap();
        }
    }

    #[test]
    fn a_file_set_that_cannot_all_be_written_leaves_the_old_set() {
        let root = tempfile::tempdir().unwrap();
        let (a, b) = (root.path().join("a.bin"), root.path().join("b.bin"));
        write_files(&[(a.clone(), b"old a".to_vec()), (b.clone(), b"old b".to_vec())]).unwrap();
        // The third file's directory is a regular file, so it cannot be staged.
        let blocked = root.path().join("a.bin").join("c.bin");
        let err = write_files(&[(a.clone(), b"new a".to_vec()), (b.clone(), b"new b".to_vec()), (blocked, vec![])])
            .unwrap_err();
        assert!(format!("{err:#}").contains("a.bin"), "{err:#}");
        assert_eq!(fs::read(&a).unwrap(), b"old a");
        assert_eq!(fs::read(&b).unwrap(), b"old b");
        let names: Vec<_> = fs::read_dir(root.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "no temporary file is left: {names:?}");
        // A target that is a directory is refused before anything is replaced.
        let dir_target = root.path().join("sub");
        fs::create_dir(&dir_target).unwrap();
        let err = write_files(&[(a.clone(), b"new a".to_vec()), (dir_target, vec![])]).unwrap_err();
        assert!(err.to_string().contains("is a directory"), "{err:#}");
        assert_eq!(fs::read(&a).unwrap(), b"old a");
        write_files(&[(a.clone(), b"new a".to_vec()), (b.clone(), b"new b".to_vec())]).unwrap();
        assert_eq!(fs::read(&b).unwrap(), b"new b");
    }

    /// A replacement that cannot be moved into place leaves the previous run where it was,
    /// whole, and the new one behind under its hidden name.
    #[test]
    fn a_replacement_that_fails_at_the_last_step_keeps_the_old_run() {
        let root = tempfile::tempdir().unwrap();
        let first = RunWriter::create(root.path(), "r").unwrap();
        first.write("a.txt", b"old").unwrap();
        let dir = first.finish(b"{\"old\": true}").unwrap();
        let second = RunWriter::create(root.path(), "r").unwrap();
        second.write("a.txt", b"new").unwrap();
        let failing = FailNextRenameIntoPlace::arm();
        let err = second.finish(b"{\"old\": false}").unwrap_err();
        drop(failing);
        assert!(format!("{err:#}").contains("injected failure"), "{err:#}");
        assert_eq!(fs::read_to_string(dir.join("a.txt")).unwrap(), "old");
        assert_eq!(fs::read_to_string(dir.join(SUMMARY_FILE)).unwrap(), "{\"old\": true}");
        require_complete(&dir).unwrap();
        let left: Vec<String> =
            fs::read_dir(root.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        assert_eq!(left.len(), 2, "the run and the failed replacement, nothing moved aside: {left:?}");
        assert_eq!(interrupted_runs(root.path()).len(), 1, "the failed replacement is a leftover");
    }

    #[test]
    fn only_a_finished_run_directory_is_complete() {
        let root = tempfile::tempdir().unwrap();
        let refusal = |dir: &Path| format!("{:#}", require_complete(dir).unwrap_err());
        // Killed between writing its summary and moving into place: the name still tells.
        let partial = root.path().join(format!(".r{PARTIAL_TAG}{DEAD_PID}"));
        fs::create_dir(&partial).unwrap();
        fs::write(partial.join(SUMMARY_FILE), "{}").unwrap();
        assert!(refusal(&partial).contains("is an incomplete run"));
        let unfinished = root.path().join("r");
        fs::create_dir(&unfinished).unwrap();
        fs::write(unfinished.join("task.toml"), "").unwrap();
        assert!(refusal(&unfinished).contains("is not a finished run (no summary.json)"));
        fs::write(unfinished.join(SUMMARY_FILE), "{}").unwrap();
        require_complete(&unfinished).unwrap();
        fs::write(unfinished.join(INCOMPLETE_FILE), "stopped\n").unwrap();
        assert!(refusal(&unfinished).contains("is an incomplete run (stopped)"));
        fs::write(unfinished.join(INCOMPLETE_FILE), "").unwrap();
        assert!(refusal(&unfinished).ends_with("is an incomplete run"), "an empty note adds no empty brackets");
        assert!(refusal(&root.path().join("missing")).contains("there is no run directory"));
    }

    /// A reader holding the old file keeps reading the old bytes: the new file replaces it
    /// whole (a rename), it is not written into it.
    #[test]
    fn an_atomic_write_replaces_the_file_instead_of_rewriting_it() {
        use std::io::Read;
        use std::os::unix::fs::MetadataExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.txt");
        fs::write(&path, "old contents").unwrap();
        let mut reader = fs::File::open(&path).unwrap();
        let inode = fs::metadata(&path).unwrap().ino();
        write_file(&path, b"new").unwrap();
        let mut seen = String::new();
        reader.read_to_string(&mut seen).unwrap();
        assert_eq!(seen, "old contents");
        assert_ne!(fs::metadata(&path).unwrap().ino(), inode);
        assert_eq!(fs::read_to_string(&path).unwrap(), "new");
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["f.txt"], "no temporary file is left");
    }

    #[test]
    fn atomic_writes_go_through_symbolic_links() {
        let dir = tempfile::tempdir().unwrap();
        let (kept, later) = (dir.path().join("kept.txt"), dir.path().join("later.txt"));
        std::fs::write(&kept, "old").unwrap();
        let (to_kept, to_later) = (dir.path().join("to-kept"), dir.path().join("to-later"));
        std::os::unix::fs::symlink("kept.txt", &to_kept).unwrap();
        std::os::unix::fs::symlink(&later, &to_later).unwrap();
        let chained = dir.path().join("chained");
        std::os::unix::fs::symlink(&to_kept, &chained).unwrap();
        write_file(&chained, b"new").unwrap();
        write_files(&[(to_later.clone(), b"made".to_vec())]).unwrap();
        assert_eq!(std::fs::read_to_string(&kept).unwrap(), "new");
        assert_eq!(std::fs::read_to_string(&later).unwrap(), "made");
        for link in [&to_kept, &to_later, &chained] {
            assert!(std::fs::symlink_metadata(link).unwrap().file_type().is_symlink(), "{}", link.display());
        }
        let looped = dir.path().join("loop");
        std::os::unix::fs::symlink("loop", &looped).unwrap();
        assert!(format!("{:#}", write_file(&looped, b"x").unwrap_err()).contains("symbolic links"));
        // No directory is made for a link's target.
        let nowhere = dir.path().join("to-nowhere");
        std::os::unix::fs::symlink(dir.path().join("missing/x.txt"), &nowhere).unwrap();
        assert!(write_file(&nowhere, b"x").is_err());
        assert!(!dir.path().join("missing").exists());
        // A set naming one file twice is refused before anything is written.
        let twice = [(kept.clone(), b"a".to_vec()), (to_kept.clone(), b"b".to_vec())];
        assert!(format!("{:#}", write_files(&twice).unwrap_err()).contains("name the same file"));
        assert_eq!(std::fs::read_to_string(&kept).unwrap(), "new");
    }

    /// Only regular files are replaced: a socket, a FIFO (through a link too) or a
    /// directory is refused and left as it was, by both writers. (Devices are refused by
    /// the same test of the file type; the test makes none, which needs root, and would
    /// not risk /dev/null.)
    #[test]
    fn atomic_writes_replace_only_regular_files() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let socket = dir.path().join("s.svg");
        let _listener = std::os::unix::net::UnixListener::bind(&socket).unwrap();
        let fifo = dir.path().join("f.csv");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let to_fifo = dir.path().join("to-fifo");
        std::os::unix::fs::symlink(&fifo, &to_fifo).unwrap();
        let folder = dir.path().join("d");
        fs::create_dir(&folder).unwrap();
        for (target, kind) in [
            (&socket, "not a regular file"),
            (&fifo, "not a regular file"),
            (&to_fifo, "not a regular file"),
            (&folder, "a directory"),
        ] {
            for error in
                [write_file(target, b"x").unwrap_err(), write_files(&[(target.clone(), b"x".to_vec())]).unwrap_err()]
            {
                let message = format!("{error:#}");
                assert!(message.contains(kind) && message.contains(&target.display().to_string()), "{message}");
            }
        }
        assert!(fs::symlink_metadata(&socket).unwrap().file_type().is_socket());
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
        assert!(fs::symlink_metadata(&to_fifo).unwrap().file_type().is_symlink());
        assert!(fs::read_dir(&folder).unwrap().next().is_none());
        let mut names: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        assert_eq!(names, ["d", "f.csv", "s.svg", "to-fifo"], "no temporary file is left");
    }

    /// The tests below check what happens to a dead process's directories only where
    /// liveness can be told; on Linux it must be.
    #[test]
    fn process_liveness_is_known_on_linux() {
        if cfg!(target_os = "linux") {
            assert_eq!(process_alive(std::process::id()), Some(true));
            assert_eq!(process_alive(DEAD_PID), Some(false));
        }
    }

    #[test]
    fn a_run_in_progress_is_not_reported_as_interrupted() {
        let root = tempfile::tempdir().unwrap();
        let writer = RunWriter::create(root.path(), "live").unwrap();
        assert!(interrupted_runs(root.path()).is_empty(), "this process is still writing it");
        let dead = root.path().join(format!(".gone{PARTIAL_TAG}{DEAD_PID}"));
        fs::create_dir(&dead).unwrap();
        if process_alive(std::process::id()) == Some(true) {
            assert_eq!(interrupted_runs(root.path()), vec![dead.clone()], "its process has exited");
        }
        let partial = writer.abandon("failed");
        let mut found = interrupted_runs(root.path());
        found.retain(|p| *p != dead);
        assert_eq!(found, vec![partial], "an abandoned run is reported while its process lives");
    }

    #[test]
    fn a_run_moved_aside_is_not_reported_as_a_partial_one() {
        let root = tempfile::tempdir().unwrap();
        let aside = root.path().join(format!(".r{PARTIAL_TAG}{DEAD_PID}{OLD_SUFFIX}"));
        fs::create_dir(&aside).unwrap();
        fs::write(aside.join(SUMMARY_FILE), b"{}").unwrap();
        assert!(interrupted_runs(root.path()).is_empty(), "{:?}", interrupted_runs(root.path()));
    }

    #[test]
    fn replacing_a_run_uses_a_unique_aside_name_and_clears_stale_ones() {
        let root = tempfile::tempdir().unwrap();
        let first = RunWriter::create(root.path(), "r").unwrap();
        first.write("a.txt", b"1").unwrap();
        first.finish(b"{}").unwrap();
        // Leftovers of a crashed replacement by a dead process, and one with this PID.
        let stale = root.path().join(format!(".r{PARTIAL_TAG}{DEAD_PID}{OLD_SUFFIX}"));
        let own = root.path().join(format!(".r{PARTIAL_TAG}{}{OLD_SUFFIX}", std::process::id()));
        for d in [&stale, &own] {
            fs::create_dir(d).unwrap();
            fs::write(d.join(SUMMARY_FILE), b"{}").unwrap();
        }
        let second = RunWriter::create(root.path(), "r").unwrap();
        second.write("a.txt", b"2").unwrap();
        let dir = second.finish(b"{}").unwrap();
        assert_eq!(fs::read(dir.join("a.txt")).unwrap(), b"2");
        assert!(!own.exists(), "a stale aside directory with this PID must not block the replacement");
        if process_alive(std::process::id()) == Some(true) {
            assert!(!stale.exists(), "a dead process's aside directory is cleared");
            let left: Vec<_> = fs::read_dir(root.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
            assert_eq!(left, vec![std::ffi::OsString::from("r")]);
        }
        assert_eq!(owner_pid(&format!(".x{PARTIAL_TAG}12{OLD_SUFFIX}")), Some(12));
        assert_eq!(owner_pid(&format!(".x{PARTIAL_TAG}12")), Some(12));
        assert!(check_name("..").is_err() && check_name("a/b").is_err() && check_name("ok").is_ok());
    }
}
