//! Reading the files a user names (task files, models, test states, run files): only regular
//! files, so that a device such as `/dev/zero` is refused instead of read until memory runs
//! out, and a FIFO instead of waited on forever.

use std::path::Path;

use anyhow::{Context, Result, ensure};

fn check_regular(path: &Path) -> Result<()> {
    let meta = std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
    ensure!(meta.is_file(), "{} is not a regular file", path.display());
    Ok(())
}

/// The bytes of the regular file at `path`.
pub fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    check_regular(path)?;
    std::fs::read(path).with_context(|| format!("reading {}", path.display()))
}

/// The text of the regular file at `path`.
pub fn read_text(path: &Path) -> Result<String> {
    check_regular(path)?;
    std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("a.txt");
        std::fs::write(&file, "text").unwrap();
        assert_eq!(read_text(&file).unwrap(), "text");
        assert_eq!(read_bytes(&file).unwrap(), b"text");
        let message = read_bytes(dir.path()).unwrap_err().to_string();
        assert!(message.ends_with("is not a regular file"), "{message}");
        if Path::new("/dev/zero").exists() {
            assert!(read_bytes(Path::new("/dev/zero")).unwrap_err().to_string().contains("not a regular file"));
        }
        assert!(format!("{:#}", read_text(&dir.path().join("missing")).unwrap_err()).contains("reading"));
    }
}
