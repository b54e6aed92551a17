//! Bounded reads of the files condex takes from outside (configs, calibrations, object files,
//! datasets, checkpoints, recordings): a file is read only when it is a regular file (not a
//! FIFO that would hang the read, nor a device such as `/dev/zero` that never ends) and no
//! larger than the kind of file may be, and never more than that many bytes are read, whatever
//! its size said. Failures are `std::io::Error`s (kind `InvalidInput` or `FileTooLarge`) whose
//! message says what the file is and what to do, so callers keep their own error that names the
//! path.

use std::io::Read;
use std::path::Path;

/// A config, calibration, poses or object file (TOML, URDF, MJCF, JSON of a run).
pub const CONFIG_MAX_BYTES: u64 = 16 << 20;
/// An index of many entries (a dataset's manifest, `objects.json`).
pub const INDEX_MAX_BYTES: u64 = 256 << 20;
/// A data file (a dataset shard, a model checkpoint).
pub const DATA_MAX_BYTES: u64 = 4 << 30;

/// The file's size, once it is known to be a regular file (symbolic links followed).
pub fn regular_file_len(path: impl AsRef<Path>) -> std::io::Result<u64> {
    let meta = std::fs::metadata(path.as_ref())?;
    if !meta.is_file() {
        let what = if meta.is_dir() { "a directory" } else { "not a regular file (a FIFO, a socket or a device)" };
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{what}: give a regular file")));
    }
    Ok(meta.len())
}

/// The bytes of a regular file of at most `max_bytes`.
pub fn read(path: impl AsRef<Path>, max_bytes: u64) -> std::io::Result<Vec<u8>> {
    let path = path.as_ref();
    let len = regular_file_len(path)?;
    if len > max_bytes {
        return Err(too_large(len, max_bytes));
    }
    let mut out = Vec::with_capacity(len as usize);
    // A file that grows while it is read still stops at the cap.
    std::fs::File::open(path)?.take(max_bytes + 1).read_to_end(&mut out)?;
    if out.len() as u64 > max_bytes {
        return Err(too_large(out.len() as u64, max_bytes));
    }
    Ok(out)
}

/// The text of a regular UTF-8 file of at most `max_bytes`.
pub fn read_to_string(path: impl AsRef<Path>, max_bytes: u64) -> std::io::Result<String> {
    String::from_utf8(read(path, max_bytes)?).map_err(|e| {
        std::io::Error::new(std::io::ErrorKind::InvalidData, format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()))
    })
}

fn too_large(len: u64, max: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::FileTooLarge,
        format!("{len} bytes, more than the {max} such a file may have: is it the right file?"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_regular_file_within_the_cap_reads_whole() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.toml");
        std::fs::write(&p, "x = 1\n").unwrap();
        assert_eq!(read_to_string(&p, 100).unwrap(), "x = 1\n");
        assert_eq!(read(&p, 6).unwrap().len(), 6);
    }

    #[test]
    fn a_large_sparse_file_is_refused_before_it_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.safetensors");
        std::fs::File::create(&p).unwrap().set_len(2 << 30).unwrap();
        let e = read(&p, 1 << 20).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::FileTooLarge);
        assert!(e.to_string().contains("2147483648 bytes"), "{e}");
    }

    #[test]
    fn devices_fifos_and_directories_are_refused_without_reading() {
        let dir = tempfile::tempdir().unwrap();
        let zero = dir.path().join("zero.urdf");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = read(&zero, CONFIG_MAX_BYTES).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let fifo = dir.path().join("fifo.toml");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let e = read_to_string(&fifo, CONFIG_MAX_BYTES).unwrap_err();
        assert!(e.to_string().contains("FIFO"), "{e}");
        let e = read(dir.path(), CONFIG_MAX_BYTES).unwrap_err();
        assert!(e.to_string().contains("a directory"), "{e}");
        assert_eq!(read(dir.path().join("none"), 10).unwrap_err().kind(), std::io::ErrorKind::NotFound);
    }

    #[test]
    fn text_that_is_not_utf8_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, [b'a', 0xFF, b'b']).unwrap();
        assert!(read_to_string(&p, 10).unwrap_err().to_string().contains("not UTF-8 text (byte 1)"));
    }
}
