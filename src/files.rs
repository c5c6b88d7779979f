//! Bounded reads of input files. Every file the tools take from a user
//! (airframes, settings, bundle metadata, nets, records, checkpoints) is
//! read through here: only a regular file (after symlinks), and only up to
//! a size stated per kind, so a symlink to `/dev/zero`, a FIFO or a file
//! that keeps growing is an error naming the file instead of a hang or an
//! allocation without end.
//!
//! The errors are `std::io::Error`s (kind `InvalidInput`) so each loader
//! reports them as it reports any unreadable file, with the path.

use std::io::{self, Read};
use std::path::Path;

/// TOML and CSV inputs (airframes, settings, metadata, rewards), bytes.
pub const TEXT_FILE_LIMIT: u64 = 1 << 20;
/// Tables (thrust sequences as CSV), bytes.
pub const TABLE_FILE_LIMIT: u64 = 64 << 20;
/// ONNX nets, bytes (the shipped nets are under 100 kB).
pub const NET_FILE_LIMIT: u64 = 64 << 20;
/// Training checkpoints (weights, optimizer state, environments), bytes.
pub const CHECKPOINT_FILE_LIMIT: u64 = 512 << 20;
/// Flight records (MCAP), bytes: about 14 hours at 250 Hz.
pub const RECORD_FILE_LIMIT: u64 = 4 << 30;

/// Reads `path` whole if it is a regular file of at most `limit` bytes.
pub fn read_bounded(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    let meta = std::fs::metadata(path)?;
    check_regular(&meta, limit)?;
    let file = std::fs::File::open(path)?;
    // The file opened may not be the one looked at (replaced in between).
    check_regular(&file.metadata()?, limit)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(too_large(bytes.len() as u64, limit));
    }
    Ok(bytes)
}

/// [`read_bounded`] for UTF-8 text.
pub fn read_bounded_string(path: &Path, limit: u64) -> io::Result<String> {
    String::from_utf8(read_bounded(path, limit)?).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("not UTF-8 text: {}", e.utf8_error()),
        )
    })
}

fn check_regular(meta: &std::fs::Metadata, limit: u64) -> io::Result<()> {
    let kind = meta.file_type();
    if !kind.is_file() {
        let what = if kind.is_dir() {
            "a directory".to_string()
        } else {
            special_kind(&kind)
        };
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("not a regular file ({what})"),
        ));
    }
    if meta.len() > limit {
        return Err(too_large(meta.len(), limit));
    }
    Ok(())
}

#[cfg(unix)]
fn special_kind(kind: &std::fs::FileType) -> String {
    use std::os::unix::fs::FileTypeExt;
    if kind.is_fifo() {
        "a FIFO".into()
    } else if kind.is_char_device() {
        "a character device".into()
    } else if kind.is_block_device() {
        "a block device".into()
    } else if kind.is_socket() {
        "a socket".into()
    } else {
        "a special file".into()
    }
}

#[cfg(not(unix))]
fn special_kind(_: &std::fs::FileType) -> String {
    "a special file".into()
}

fn too_large(len: u64, limit: u64) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("{len} bytes or more, over the {limit}-byte limit for this kind of file"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("wp-files-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn regular_files_within_the_limit_are_read() {
        let d = scratch("ok");
        let p = d.join("a.toml");
        std::fs::write(&p, "x = 1\n").unwrap();
        assert_eq!(read_bounded_string(&p, 6).unwrap(), "x = 1\n");
        let e = read_bounded(&p, 5).unwrap_err().to_string();
        assert!(e.contains("over the 5-byte limit"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn devices_fifos_directories_and_links_to_them_are_refused_at_once() {
        let d = scratch("special");
        let link = d.join("zero.toml");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        let e = read_bounded(&link, TEXT_FILE_LIMIT)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a character device"), "{e}");
        let e = read_bounded(&d, TEXT_FILE_LIMIT).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        let fifo = d.join("fifo.onnx");
        let _ = std::fs::remove_file(&fifo);
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success());
        if made {
            // Opening a FIFO blocks until a writer comes: it must not be opened.
            let e = read_bounded(&fifo, NET_FILE_LIMIT).unwrap_err().to_string();
            assert!(e.contains("a FIFO"), "{e}");
        }
    }
}
