//! Where the service's files live: the data directory (the embedded default) or an S3 bucket
//! (`BRIDGESEG_STORAGE=s3://bucket/prefix`, through the `object_store` crate), so that API
//! and worker processes on different machines see the same scans, views and results.
//!
//! Every file has a key, the same on both backends: `scans/ID/scan.EXT`,
//! `scans/ID/views/NAME`, `jobs/ID/ATTEMPT/NAME`. A key is written completely before a row
//! points at it: on disk under a temporary name then renamed, in a bucket by a single PUT or
//! a multipart upload, which S3 makes visible only once it is complete. Workers run their
//! tasks on local files: a scan is fetched into the worker's scratch directory and the
//! task's outputs are moved (disk) or uploaded (bucket) into place.
//!
//! S3 settings come from the standard variables `object_store` reads: `AWS_ACCESS_KEY_ID`,
//! `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, `AWS_ENDPOINT` (an S3-compatible server) and
//! `AWS_ALLOW_HTTP=true` (a plain-HTTP endpoint).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use bytes::Bytes;
use futures_util::stream::{BoxStream, StreamExt, TryStreamExt};
use object_store::path::Path as Key;
use object_store::{GetOptions, GetRange, ObjectStore, PutPayload};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Below this size a file goes to a bucket in one PUT; above, as a multipart upload of parts
/// this large (S3's parts are 5 MiB to 5 GiB, except the last).
pub const PART_BYTES: usize = 16 << 20;

/// Where files live.
#[derive(Clone)]
pub enum Storage {
    /// Under this directory (the data directory).
    Local(PathBuf),
    /// In a bucket, under a prefix.
    Bucket {
        /// The bucket.
        store: Arc<dyn ObjectStore>,
        /// The keys' prefix ("" for none).
        prefix: String,
        /// `s3://bucket/prefix`, for messages.
        url: String,
    },
}

impl std::fmt::Debug for Storage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Storage::Local(p) => write!(f, "Local({})", p.display()),
            Storage::Bucket { url, .. } => write!(f, "Bucket({url})"),
        }
    }
}

/// A byte range of a download: `start..end` of an object of `total` bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Span {
    /// First byte.
    pub start: u64,
    /// One past the last byte.
    pub end: u64,
    /// The object's size.
    pub total: u64,
}

/// A download: its span and its bytes.
pub struct Download {
    /// What is sent.
    pub span: Span,
    /// The bytes of `span`.
    pub body: BoxStream<'static, std::io::Result<Bytes>>,
}

impl Storage {
    /// The storage `url` names (`s3://bucket/prefix`), or the data directory `data_dir` when
    /// it is `None`.
    pub fn open(url: Option<&str>, data_dir: &Path) -> Result<Storage> {
        let Some(url) = url else { return Ok(Storage::Local(data_dir.to_path_buf())) };
        let Some(rest) = url.strip_prefix("s3://") else {
            bail!("storage {url:?} is not an s3://bucket/prefix URL (leave BRIDGESEG_STORAGE unset to keep files in the data directory)");
        };
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            bail!("storage {url:?} names no bucket");
        }
        let store =
            object_store::aws::AmazonS3Builder::from_env().with_bucket_name(bucket).build().with_context(|| format!("cannot use the bucket of {url}"))?;
        Ok(Storage::Bucket { store: Arc::new(store), prefix: prefix.trim_matches('/').to_string(), url: url.to_string() })
    }

    /// Whether files live in a bucket.
    pub fn is_bucket(&self) -> bool {
        matches!(self, Storage::Bucket { .. })
    }

    /// The backend's name, for logs and /readyz.
    pub fn backend(&self) -> &'static str {
        if self.is_bucket() {
            "s3"
        } else {
            "local"
        }
    }

    fn key(prefix: &str, key: &str) -> Key {
        if prefix.is_empty() {
            Key::from(key)
        } else {
            Key::from(format!("{prefix}/{key}"))
        }
    }

    /// The path of `key` on disk (local storage only).
    pub fn local_path(&self, key: &str) -> Option<PathBuf> {
        match self {
            Storage::Local(root) => Some(root.join(key)),
            Storage::Bucket { .. } => None,
        }
    }

    /// Whether the storage answers (a list of one key in a bucket).
    pub async fn ping(&self) -> bool {
        match self {
            Storage::Local(root) => tokio::fs::metadata(root).await.is_ok(),
            Storage::Bucket { store, prefix, .. } => {
                let p = Self::key(prefix, "scans");
                store.list_with_delimiter(Some(&p)).await.is_ok()
            }
        }
    }

    /// Move the local file `from` to `key` (renamed on disk; uploaded, then removed, to a
    /// bucket).
    pub async fn move_in(&self, from: &Path, key: &str) -> Result<()> {
        match self {
            Storage::Local(root) => {
                let dest = root.join(key);
                tokio::fs::create_dir_all(dest.parent().expect("a key has a parent")).await?;
                tokio::fs::rename(from, &dest).await.with_context(|| format!("cannot move a file into {key}"))?;
            }
            Storage::Bucket { store, prefix, .. } => {
                upload_file(store, &Self::key(prefix, key), from).await.with_context(|| format!("cannot upload {key}"))?;
                let _ = tokio::fs::remove_file(from).await;
            }
        }
        Ok(())
    }

    /// Move every file of the local directory `from` under `key_dir` (on disk the directory
    /// replaces `key_dir`; in a bucket each file is uploaded).
    pub async fn move_dir_in(&self, from: &Path, key_dir: &str) -> Result<()> {
        match self {
            Storage::Local(root) => {
                let dest = root.join(key_dir);
                let _ = tokio::fs::remove_dir_all(&dest).await;
                tokio::fs::create_dir_all(dest.parent().expect("a key has a parent")).await?;
                tokio::fs::rename(from, &dest).await.with_context(|| format!("cannot move files into {key_dir}"))?;
            }
            Storage::Bucket { .. } => {
                let mut rd = tokio::fs::read_dir(from).await?;
                while let Some(e) = rd.next_entry().await? {
                    let name = e.file_name().to_string_lossy().to_string();
                    self.move_in(&e.path(), &format!("{key_dir}/{name}")).await?;
                }
            }
        }
        Ok(())
    }

    /// A local file holding `key`: the file itself on disk, else a copy fetched into
    /// `scratch` (streamed; the caller removes it).
    pub async fn local_copy(&self, key: &str, scratch: &Path) -> Result<PathBuf> {
        match self {
            Storage::Local(root) => Ok(root.join(key)),
            Storage::Bucket { store, prefix, .. } => {
                let mut stream = store.get(&Self::key(prefix, key)).await.with_context(|| format!("cannot fetch {key}"))?.into_stream();
                let mut file = tokio::fs::File::create(scratch).await.with_context(|| format!("cannot create {}", scratch.display()))?;
                while let Some(chunk) = stream.next().await {
                    file.write_all(&chunk.with_context(|| format!("cannot fetch {key}"))?).await?;
                }
                file.sync_all().await?;
                Ok(scratch.to_path_buf())
            }
        }
    }

    /// All of `key` (for small files: a view's image, index or surface).
    pub async fn read(&self, key: &str) -> Result<Vec<u8>> {
        match self {
            Storage::Local(root) => Ok(tokio::fs::read(root.join(key)).await.with_context(|| format!("cannot read {key}"))?),
            Storage::Bucket { store, prefix, .. } => {
                Ok(store.get(&Self::key(prefix, key)).await.with_context(|| format!("cannot fetch {key}"))?.bytes().await?.to_vec())
            }
        }
    }

    /// Stream `key`, all of it or the bytes `range` asks for (`(start, end inclusive)`, as an
    /// HTTP Range; `(None, Some(n))` is the last n bytes). `Ok(Err(total))` when the range
    /// is not satisfiable.
    pub async fn download(&self, key: &str, range: Option<ByteRange>) -> Result<std::result::Result<Download, u64>> {
        let total = match self {
            Storage::Local(root) => tokio::fs::metadata(root.join(key)).await.with_context(|| format!("cannot open {key}"))?.len(),
            Storage::Bucket { store, prefix, .. } => store.head(&Self::key(prefix, key)).await.with_context(|| format!("cannot fetch {key}"))?.size,
        };
        let span = match range {
            None => Span { start: 0, end: total, total },
            Some(r) => match resolve_range(r, total) {
                Some((start, end)) => Span { start, end, total },
                None => return Ok(Err(total)),
            },
        };
        let body: BoxStream<'static, std::io::Result<Bytes>> = match self {
            Storage::Local(root) => {
                let mut file = tokio::fs::File::open(root.join(key)).await?;
                if span.start > 0 {
                    use tokio::io::AsyncSeekExt;
                    file.seek(std::io::SeekFrom::Start(span.start)).await?;
                }
                tokio_util::io::ReaderStream::with_capacity(file.take(span.end - span.start), 1 << 16).boxed()
            }
            Storage::Bucket { store, prefix, .. } => {
                if span.start == span.end {
                    futures_util::stream::empty().boxed()
                } else {
                    let opts = GetOptions { range: Some(GetRange::Bounded(span.start..span.end)), ..Default::default() };
                    let got = store.get_opts(&Self::key(prefix, key), opts).await.with_context(|| format!("cannot fetch {key}"))?;
                    got.into_stream().map_err(std::io::Error::other).boxed()
                }
            }
        };
        Ok(Ok(Download { span, body }))
    }

    /// Remove every file under `key_dir` (nothing there is fine).
    pub async fn delete_dir(&self, key_dir: &str) -> Result<()> {
        match self {
            Storage::Local(root) => {
                match tokio::fs::remove_dir_all(root.join(key_dir)).await {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e.into()),
                    _ => {}
                }
                Ok(())
            }
            Storage::Bucket { store, prefix, .. } => {
                let p = Self::key(prefix, key_dir);
                let keys = store.list(Some(&p)).map_ok(|m| m.location).boxed();
                let mut gone = store.delete_stream(keys);
                while let Some(r) = gone.next().await {
                    match r {
                        Ok(_) | Err(object_store::Error::NotFound { .. }) => {}
                        Err(e) => return Err(anyhow::Error::new(e).context(format!("cannot delete {key_dir}"))),
                    }
                }
                Ok(())
            }
        }
    }

    /// The names directly under `key_dir` (files and directories).
    pub async fn children(&self, key_dir: &str) -> Result<Vec<String>> {
        match self {
            Storage::Local(root) => {
                let mut out = Vec::new();
                if let Ok(mut rd) = tokio::fs::read_dir(root.join(key_dir)).await {
                    while let Some(e) = rd.next_entry().await? {
                        out.push(e.file_name().to_string_lossy().to_string());
                    }
                }
                Ok(out)
            }
            Storage::Bucket { store, prefix, .. } => {
                let p = Self::key(prefix, key_dir);
                let list = store.list_with_delimiter(Some(&p)).await?;
                let names = list.common_prefixes.iter().chain(list.objects.iter().map(|o| &o.location)).filter_map(|k| k.filename().map(String::from));
                Ok(names.collect())
            }
        }
    }

    /// Every key under `key_dir` (a bucket listing; the tests' orphan check).
    pub async fn keys_under(&self, key_dir: &str) -> Result<Vec<String>> {
        match self {
            Storage::Local(root) => {
                let mut out = Vec::new();
                let mut stack = vec![root.join(key_dir)];
                while let Some(d) = stack.pop() {
                    let Ok(mut rd) = tokio::fs::read_dir(&d).await else { continue };
                    while let Some(e) = rd.next_entry().await? {
                        if e.file_type().await?.is_dir() {
                            stack.push(e.path());
                        } else {
                            out.push(e.path().strip_prefix(root).unwrap_or(&e.path()).to_string_lossy().to_string());
                        }
                    }
                }
                Ok(out)
            }
            Storage::Bucket { store, prefix, .. } => {
                let p = Self::key(prefix, key_dir);
                let metas: Vec<_> = store.list(Some(&p)).try_collect().await?;
                let cut = if prefix.is_empty() { 0 } else { prefix.len() + 1 };
                Ok(metas.into_iter().map(|m| m.location.to_string()[cut..].to_string()).collect())
            }
        }
    }

    /// A writer of a new upload that becomes `key` on [`Upload::finish`]: on disk a part file
    /// `part` renamed into place; in a bucket a multipart upload to `key` itself, which S3
    /// shows only once complete (an abandoned one is not an object; a bucket lifecycle rule
    /// `AbortIncompleteMultipartUpload` reclaims its parts).
    pub async fn upload(&self, key: &str, part: &Path) -> std::io::Result<Upload> {
        Ok(match self {
            Storage::Local(root) => Upload::Local { file: tokio::fs::File::create(part).await?, part: part.to_path_buf(), dest: root.join(key) },
            Storage::Bucket { store, prefix, .. } => {
                Upload::Bucket(Box::new(object_store::buffered::BufWriter::with_capacity(store.clone(), Self::key(prefix, key), PART_BYTES)))
            }
        })
    }
}

/// An upload in progress (see [`Storage::upload`]).
pub enum Upload {
    /// A part file.
    Local {
        /// The open part.
        file: tokio::fs::File,
        /// Its path.
        part: PathBuf,
        /// Where it goes.
        dest: PathBuf,
    },
    /// A (multipart) upload to the bucket.
    Bucket(Box<object_store::buffered::BufWriter>),
}

impl Upload {
    /// Append `chunk`.
    pub async fn write(&mut self, chunk: &[u8]) -> std::io::Result<()> {
        match self {
            Upload::Local { file, .. } => file.write_all(chunk).await,
            Upload::Bucket(w) => w.write_all(chunk).await,
        }
    }

    /// Make the upload its key: fsync and rename, or complete the multipart upload.
    pub async fn finish(self) -> std::io::Result<()> {
        match self {
            Upload::Local { file, part, dest } => {
                file.sync_all().await?;
                drop(file);
                tokio::fs::create_dir_all(dest.parent().expect("a key has a parent")).await?;
                tokio::fs::rename(&part, &dest).await
            }
            Upload::Bucket(mut w) => w.shutdown().await,
        }
    }

    /// Drop the upload: remove the part, or abort the multipart upload.
    pub async fn abort(self) {
        match self {
            Upload::Local { file, part, .. } => {
                drop(file);
                let _ = tokio::fs::remove_file(&part).await;
            }
            Upload::Bucket(mut w) => {
                let _ = w.abort().await;
            }
        }
    }
}

/// Upload the local file `from` to `key`: one PUT below [`PART_BYTES`], else a multipart
/// upload, read in parts (never whole in memory).
async fn upload_file(store: &Arc<dyn ObjectStore>, key: &Key, from: &Path) -> Result<()> {
    let len = tokio::fs::metadata(from).await?.len();
    if len <= PART_BYTES as u64 {
        let bytes = tokio::fs::read(from).await?;
        store.put(key, PutPayload::from(bytes)).await?;
        return Ok(());
    }
    let mut w = object_store::buffered::BufWriter::with_capacity(store.clone(), key.clone(), PART_BYTES);
    let mut file = tokio::fs::File::open(from).await?;
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).await?;
        if n == 0 {
            break;
        }
        if let Err(e) = w.write_all(&buf[..n]).await {
            let _ = w.abort().await;
            return Err(e.into());
        }
    }
    w.shutdown().await?;
    Ok(())
}

/// `start..end` of an HTTP byte range `(first, last inclusive)` on an object of `total`
/// bytes; `(None, Some(n))` is the last n bytes. `None` when it is not satisfiable.
pub fn resolve_range(r: ByteRange, total: u64) -> Option<(u64, u64)> {
    match r {
        (Some(a), b) if a < total => Some((a, b.map_or(total, |b| b.saturating_add(1).min(total)))).filter(|(a, b)| a < b),
        (None, Some(n)) if n > 0 && total > 0 => Some((total.saturating_sub(n), total)),
        _ => None,
    }
}

/// One HTTP byte range: `(first, last inclusive)`; `(None, Some(n))` is the last n bytes.
pub type ByteRange = (Option<u64>, Option<u64>);

/// A `Range` header that is not a byte range.
#[derive(Debug, PartialEq, Eq)]
pub struct BadRange;

/// Parse an HTTP `Range` header of one byte range (`bytes=A-B`, `bytes=A-`, `bytes=-N`).
/// `Ok(None)` when absent; several ranges are read as the whole file (`Ok(None)`), which
/// RFC 9110 allows.
pub fn parse_range(header: Option<&str>) -> std::result::Result<Option<ByteRange>, BadRange> {
    let Some(h) = header else { return Ok(None) };
    let spec = h.trim().strip_prefix("bytes=").ok_or(BadRange)?;
    if spec.contains(',') {
        return Ok(None);
    }
    let (a, b) = spec.split_once('-').ok_or(BadRange)?;
    let num = |s: &str| if s.trim().is_empty() { Ok(None) } else { s.trim().parse::<u64>().map(Some).map_err(|_| BadRange) };
    let (a, b) = (num(a)?, num(b)?);
    match (a, b) {
        (None, None) => Err(BadRange),
        (Some(a), Some(b)) if b < a => Err(BadRange),
        r => Ok(Some(r)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_are_read_as_rfc_9110_says() {
        assert_eq!(parse_range(None), Ok(None));
        assert_eq!(parse_range(Some("bytes=0-99")), Ok(Some((Some(0), Some(99)))));
        assert_eq!(parse_range(Some("bytes=100-")), Ok(Some((Some(100), None))));
        assert_eq!(parse_range(Some("bytes=-5")), Ok(Some((None, Some(5)))));
        assert_eq!(parse_range(Some("bytes=0-1,5-6")), Ok(None));
        assert!(parse_range(Some("bytes=5-1")).is_err() && parse_range(Some("items=0-1")).is_err() && parse_range(Some("bytes=-")).is_err());
        assert_eq!(resolve_range((Some(0), Some(99)), 50), Some((0, 50)), "a range past the end is cut");
        assert_eq!(resolve_range((Some(10), None), 50), Some((10, 50)));
        assert_eq!(resolve_range((None, Some(5)), 50), Some((45, 50)));
        assert_eq!(resolve_range((None, Some(500)), 50), Some((0, 50)));
        assert_eq!(resolve_range((Some(50), None), 50), None, "a start at the end is not satisfiable");
        assert_eq!(resolve_range((None, Some(0)), 50), None);
    }

    async fn both() -> Vec<(Storage, tempfile::TempDir)> {
        let dir = tempfile::tempdir().unwrap();
        let mut out = vec![(Storage::open(None, dir.path()).unwrap(), dir)];
        if let Some(url) = crate::testing::fresh_bucket("pre/fix").await {
            out.push((Storage::open(Some(&url), Path::new("/nonexistent")).unwrap(), tempfile::tempdir().unwrap()));
        }
        out
    }

    #[tokio::test]
    async fn files_move_in_stream_out_by_range_and_go_with_their_directory() {
        for (s, scratch) in both().await {
            let scratch = scratch.path();
            // A multipart-sized upload, written in odd chunks, then read back by ranges.
            let big: Vec<u8> = (0..(PART_BYTES + 3_000_000)).map(|i| (i % 251) as u8).collect();
            let mut up = s.upload("scans/a/scan.ply", &scratch.join("a.part")).await.unwrap();
            for c in big.chunks(777_777) {
                up.write(c).await.unwrap();
            }
            up.finish().await.unwrap();
            let all = |d: Download| async move {
                d.body
                    .try_fold(Vec::new(), |mut v, b| async move {
                        v.extend_from_slice(&b);
                        Ok(v)
                    })
                    .await
                    .unwrap()
            };
            let d = s.download("scans/a/scan.ply", None).await.unwrap().unwrap();
            assert_eq!(d.span, Span { start: 0, end: big.len() as u64, total: big.len() as u64 });
            assert!(all(d).await == big, "{s:?}: the whole file back");
            let d = s.download("scans/a/scan.ply", Some((Some(1_000), Some(1_999)))).await.unwrap().unwrap();
            assert_eq!(all(d).await, big[1_000..2_000]);
            let d = s.download("scans/a/scan.ply", Some((None, Some(10)))).await.unwrap().unwrap();
            assert_eq!(all(d).await, big[big.len() - 10..]);
            assert_eq!(s.download("scans/a/scan.ply", Some((Some(u64::MAX - 1), None))).await.unwrap().err(), Some(big.len() as u64));
            // An aborted upload leaves nothing.
            let mut up = s.upload("scans/b/scan.ply", &scratch.join("b.part")).await.unwrap();
            up.write(b"half").await.unwrap();
            up.abort().await;
            assert!(s.read("scans/b/scan.ply").await.is_err(), "{s:?}: an aborted upload is no file");
            // Local files moved in, one and a directory; fetched back to a local copy.
            std::fs::write(scratch.join("one"), b"1").unwrap();
            s.move_in(&scratch.join("one"), "jobs/j/r-1/result.ply").await.unwrap();
            std::fs::create_dir_all(scratch.join("views")).unwrap();
            std::fs::write(scratch.join("views/v0.png"), b"png").unwrap();
            std::fs::write(scratch.join("views/v1.png"), b"png1").unwrap();
            s.move_dir_in(&scratch.join("views"), "scans/a/views").await.unwrap();
            assert_eq!(s.read("scans/a/views/v1.png").await.unwrap(), b"png1");
            let copy = s.local_copy("jobs/j/r-1/result.ply", &scratch.join("copy")).await.unwrap();
            assert_eq!(std::fs::read(copy).unwrap(), b"1");
            let mut kids = s.children("scans/a").await.unwrap();
            kids.sort();
            assert_eq!(kids, ["scan.ply", "views"], "{s:?}");
            assert_eq!(s.children("jobs/j").await.unwrap(), ["r-1"]);
            // Deleting a directory deletes every key under it, and only those.
            s.delete_dir("scans/a").await.unwrap();
            s.delete_dir("scans/none").await.unwrap();
            assert!(s.keys_under("scans").await.unwrap().is_empty(), "{s:?}");
            assert_eq!(s.keys_under("jobs").await.unwrap(), ["jobs/j/r-1/result.ply"]);
            assert!(s.ping().await);
        }
    }
}
