//! File-system edges of the CLI: reading a cloud from a path with a progress bar, and
//! writing outputs atomically (temporary name in the same directory, fsync, rename), so
//! an interrupted run never leaves a half-written file under the final name.

use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use pipeline::cloud::{Format, PointCloud};
use pipeline::io::{ReadOptions, WriteOptions};

/// A reader that advances a progress bar by the bytes it delivers.
struct Counting<R> {
    inner: R,
    bar: ProgressBar,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.bar.inc(n as u64);
        Ok(n)
    }
}

impl<R: Seek> Seek for Counting<R> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        let p = self.inner.seek(pos)?;
        self.bar.set_position(p);
        Ok(p)
    }
}

/// A byte-progress bar on stderr, hidden when `quiet` (indicatif also hides it when stderr
/// is not a terminal).
pub fn bytes_bar(len: u64, msg: &str, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {bytes}/{total_bytes} {bytes_per_sec} eta {eta}").expect("valid template").progress_chars("=> "),
    );
    bar.set_message(msg.to_string());
    bar
}

/// Read a point cloud from `path` (format sniffed from content, then extension).
pub fn read_cloud(path: &Path, opts: &ReadOptions, quiet: bool) -> Result<PointCloud> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let len = file.metadata().map(|m| m.len()).unwrap_or(0);
    let bar = bytes_bar(len, "reading", quiet);
    let name = path.file_name().map(|n| n.to_string_lossy().to_string());
    let counting = Counting { inner: file, bar: bar.clone() };
    let cloud = pipeline::io::read_file(counting, name.as_deref(), opts).with_context(|| format!("cannot read {}", path.display()));
    bar.finish_and_clear();
    cloud
}

/// The output format for `path`, from its extension.
pub fn format_of(path: &Path) -> Result<Format> {
    let name = path.to_string_lossy();
    match Format::from_extension(&name) {
        Some(Format::Pts) => bail!("{}: PTS output is not supported; use .ply, .las, .laz or .xyz", path.display()),
        Some(Format::E57) => bail!("{}: E57 output is not supported; use .ply, .las, .laz or .xyz", path.display()),
        Some(f) => Ok(f),
        None => bail!("{}: unknown output extension; use .ply, .las, .laz or .xyz", path.display()),
    }
}

/// Write `cloud` (with optional labels) to `path` atomically.
pub fn write_cloud(path: &Path, cloud: &PointCloud, labels: Option<&[pipeline::labels::Label]>, opts: &WriteOptions) -> Result<()> {
    let format = format_of(path)?;
    write_atomic(path, |file| {
        let w = pipeline::io::write(BufWriter::with_capacity(1 << 20, file.try_clone()?), format, cloud, labels, opts)?;
        w.into_inner().map_err(|e| e.into_error())?;
        Ok(())
    })
}

/// Run `f` on a temporary file beside `path`, fsync it, then rename it into place.
pub fn write_atomic(path: &Path, f: impl FnOnce(&File) -> Result<()>) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let tmp: PathBuf = dir.join(format!(".{}.tmp-{}", path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default(), std::process::id()));
    let result = (|| -> Result<()> {
        let file = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        f(&file)?;
        file.sync_all()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e.context(format!("cannot write {}", path.display())));
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} into place", path.display()))?;
    Ok(())
}

/// Write bytes atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |mut file| {
        std::io::Write::write_all(&mut file, bytes)?;
        Ok(())
    })
}

/// Size and hex SHA-256 of a file, read in blocks.
pub fn size_and_sha256(path: &Path) -> Result<(u64, String)> {
    use sha2::{Digest, Sha256};
    let mut f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut n = 0u64;
    loop {
        let k = std::io::Read::read(&mut f, &mut buf)?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((n, hex::encode(h.finalize())))
}
