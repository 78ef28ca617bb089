//! Where a corpus is read from and outputs are written to: a local directory, or a prefix of an
//! object store — `s3://bucket/prefix` (AWS S3 and S3-compatible stores), `gs://bucket/prefix`,
//! `az://container/prefix` (and the other Azure forms the `object_store` crate parses).
//!
//! The operations are the ones the dataset's guarantees rest on:
//! - [`Store::put`] makes a file or an object appear whole or not at all: a file is written to a
//!   temporary name and renamed (`write_atomic`); an object is one PUT, or for a large one a
//!   multipart upload that is aborted when any part fails, so no half-written object is ever
//!   visible and none is left billed;
//! - [`Store::exists`] is what a rerun skips a written clip by;
//! - [`Store::list`] names the children of a prefix (objects and "directories").
//!
//! Credentials come from the environment, as each store's SDK reads them: `AWS_ACCESS_KEY_ID`,
//! `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`, `AWS_REGION`, `AWS_ENDPOINT` (an S3-compatible
//! server), `AWS_ALLOW_HTTP`; `GOOGLE_SERVICE_ACCOUNT`; `AZURE_STORAGE_ACCOUNT_NAME`,
//! `AZURE_STORAGE_ACCOUNT_KEY`…, and for S3 from the AWS command line's profile
//! (`~/.aws/credentials` and `~/.aws/config`, `AWS_PROFILE`: `aws_profile`) where the
//! environment names none. They never appear in a message: errors name the object's URL and
//! what the store answered.
//!
//! Requests are retried by the client ([`RETRY_TIMEOUT`] at most), so a store's brief outage is
//! ridden out and a dead one is reported, not waited on for ever.

use crate::DataError;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// How long a request is retried before its error is reported (a store that is down).
pub const RETRY_TIMEOUT: Duration = Duration::from_secs(30);

/// Objects up to this size go up in one PUT; larger ones (recordings) in parts of this size.
const PART_BYTES: usize = 16 << 20;

/// A local directory or an object-store prefix.
#[derive(Clone, Debug)]
pub enum Store {
    Local(PathBuf),
    Objects(Objects),
}

/// A prefix of one object store, with the runtime its requests run on.
#[derive(Clone)]
pub struct Objects {
    /// The prefix as the user gave it, without a trailing '/': what messages name.
    url: String,
    store: Arc<dyn ObjectStore>,
    prefix: ObjectPath,
    rt: Arc<tokio::runtime::Runtime>,
}

impl std::fmt::Debug for Objects {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.url)
    }
}

/// One child of a listed prefix: its name, whether it holds further entries, and its size in
/// bytes (0 for a directory).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Entry {
    pub name: String,
    pub dir: bool,
    pub size: u64,
}

/// Whether `location` names an object store (a URL with a scheme other than `file`), not a
/// local path.
pub fn is_url(location: &str) -> bool {
    match location.split_once("://") {
        Some((scheme, _)) => {
            scheme != "file"
                && !scheme.is_empty()
                && scheme
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c))
        }
        None => false,
    }
}

impl Store {
    /// The store at `location`: an object-store URL (credentials from the environment), else
    /// a local directory (`file://` stripped).
    pub fn open(location: &str) -> Result<Self, DataError> {
        if !is_url(location) {
            let path = location.strip_prefix("file://").unwrap_or(location);
            return Ok(Store::Local(PathBuf::from(path)));
        }
        Objects::open(location, &[]).map(Store::Objects)
    }

    /// [`Store::open`] with configuration beside the environment's, as the store's SDK names
    /// its keys (`aws_access_key_id`, `aws_endpoint`, `google_service_account`, …): a client
    /// set up by a program rather than by its environment.
    pub fn open_with(location: &str, options: &[(&str, &str)]) -> Result<Self, DataError> {
        match is_url(location) {
            true => Objects::open(location, options).map(Store::Objects),
            false => Self::open(location),
        }
    }

    /// [`Store::open`] of a path given on a command line (one that is not UTF-8 is a local
    /// path, kept as it is).
    pub fn open_path(location: &Path) -> Result<Self, DataError> {
        match location.to_str() {
            Some(s) => Self::open(s),
            None => Ok(Store::Local(location.to_path_buf())),
        }
    }

    /// The store under the child `name` (a directory, or a longer prefix).
    pub fn child(&self, name: &str) -> Store {
        match self {
            Store::Local(d) => Store::Local(d.join(name)),
            Store::Objects(o) => Store::Objects(Objects {
                url: format!("{}/{name}", o.url),
                prefix: o.key(name),
                ..o.clone()
            }),
        }
    }

    /// Where `name` is, as messages name it.
    pub fn describe(&self, name: &str) -> String {
        match self {
            Store::Local(d) => d.join(name).display().to_string(),
            Store::Objects(o) => format!("{}/{name}", o.url),
        }
    }

    /// The store itself, as messages name it.
    pub fn location(&self) -> String {
        match self {
            Store::Local(d) => d.display().to_string(),
            Store::Objects(o) => o.url.clone(),
        }
    }

    /// The local directory, for a store that is one.
    pub fn local_dir(&self) -> Option<&Path> {
        match self {
            Store::Local(d) => Some(d),
            Store::Objects(_) => None,
        }
    }

    /// That the store answers, with these credentials, and its bucket exists: one listing of
    /// the prefix, so that a writer fails before it computes anything (an object store would
    /// otherwise say so only at the first put, and a server that makes buckets on demand not
    /// at all). A local directory is created.
    pub fn check(&self) -> Result<(), DataError> {
        match self {
            Store::Local(d) => std::fs::create_dir_all(d).map_err(|e| DataError::io(d, e)),
            Store::Objects(o) => {
                o.rt.block_on(o.store.list_with_delimiter(Some(&o.prefix)))
                    .map(|_| ())
                    .map_err(|e| o.error("", e))
            }
        }
    }

    /// Whether `name` exists (a file, or an object).
    pub fn exists(&self, name: &str) -> Result<bool, DataError> {
        match self {
            Store::Local(d) => Ok(d.join(name).exists()),
            Store::Objects(o) => match o.rt.block_on(o.store.head(&o.key(name))) {
                Ok(_) => Ok(true),
                Err(object_store::Error::NotFound { .. }) => Ok(false),
                Err(e) => Err(o.error(name, e)),
            },
        }
    }

    /// The bytes of `name`, bounded as every input file is (`read_file`).
    pub fn get(&self, name: &str) -> Result<Vec<u8>, DataError> {
        match self {
            Store::Local(d) => crate::read_file(&d.join(name)),
            Store::Objects(o) => match o.fetch(name)? {
                Some((bytes, _)) => Ok(bytes),
                None => Err(DataError::Store {
                    location: self.describe(name),
                    why: "no such object".into(),
                }),
            },
        }
    }

    /// The `.npz` archive `name` ([`Store::get`], then parsed; errors name its location).
    pub fn npz(&self, name: &str) -> Result<crate::Npz, DataError> {
        crate::Npz::from_bytes(&self.get(name)?, &self.describe(name))
    }

    /// Write `name` whole or not at all: atomically renamed into place (and synced) on disk,
    /// one PUT (or a multipart upload, aborted on failure) in an object store.
    pub fn put(&self, name: &str, bytes: &[u8]) -> Result<(), DataError> {
        match self {
            Store::Local(d) => crate::write_atomic(&d.join(name), bytes),
            Store::Objects(o) => o.rt.block_on(o.upload(name, bytes.chunks(PART_BYTES))),
        }
    }

    /// Remove `name` (gone already is fine).
    pub fn delete(&self, name: &str) -> Result<(), DataError> {
        match self {
            Store::Local(d) => match std::fs::remove_file(d.join(name)) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    Err(DataError::io(&d.join(name), e))
                }
                _ => Ok(()),
            },
            Store::Objects(o) => match o.rt.block_on(o.store.delete(&o.key(name))) {
                Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
                Err(e) => Err(o.error(name, e)),
            },
        }
    }

    /// Copy the local file `from` to `name` (whole or not at all), in parts for a large one.
    pub fn put_file(&self, name: &str, from: &Path) -> Result<(), DataError> {
        match self {
            Store::Local(d) => {
                let to = d.join(name);
                if to == from {
                    return Ok(());
                }
                crate::write_atomic(
                    &to,
                    &std::fs::read(from).map_err(|e| DataError::io(from, e))?,
                )
            }
            Store::Objects(o) => {
                let mut f = std::fs::File::open(from).map_err(|e| DataError::io(from, e))?;
                let len = f.metadata().map_err(|e| DataError::io(from, e))?.len();
                if len <= PART_BYTES as u64 {
                    let bytes = std::fs::read(from).map_err(|e| DataError::io(from, e))?;
                    return o
                        .rt
                        .block_on(o.upload(name, std::iter::once(bytes.as_slice())));
                }
                // Part by part as it is read: one part in memory, however large the file.
                o.rt.block_on(o.upload_parts(name, || {
                    use std::io::Read;
                    let mut part = Vec::with_capacity(PART_BYTES);
                    (&mut f)
                        .take(PART_BYTES as u64)
                        .read_to_end(&mut part)
                        .map_err(|e| DataError::io(from, e))?;
                    Ok((!part.is_empty()).then_some(part))
                }))
            }
        }
    }

    /// The children of the store (or of its child `under`), sorted by name: files and
    /// directories on disk; objects and common prefixes in an object store. A directory or
    /// prefix that does not exist has none.
    pub fn list(&self, under: Option<&str>) -> Result<Vec<Entry>, DataError> {
        let mut out: Vec<Entry> = match self {
            Store::Local(d) => {
                let dir = under.map_or(d.clone(), |u| d.join(u));
                let entries = match std::fs::read_dir(&dir) {
                    Ok(e) => e,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
                    Err(e) => return Err(DataError::io(&dir, e)),
                };
                entries
                    .filter_map(|e| e.ok())
                    .map(|e| {
                        let meta = std::fs::metadata(e.path()).ok();
                        Entry {
                            name: e.file_name().to_string_lossy().into_owned(),
                            dir: meta.as_ref().is_some_and(|m| m.is_dir()),
                            size: meta.filter(|m| m.is_file()).map_or(0, |m| m.len()),
                        }
                    })
                    .collect()
            }
            Store::Objects(o) => {
                let prefix = under.map_or(o.prefix.clone(), |u| o.key(u));
                let listed =
                    o.rt.block_on(o.store.list_with_delimiter(Some(&prefix)))
                        .map_err(|e| o.error(under.unwrap_or(""), e))?;
                let name = |p: &ObjectPath| p.filename().unwrap_or_default().to_string();
                listed
                    .common_prefixes
                    .iter()
                    .map(|p| Entry {
                        name: name(p),
                        dir: true,
                        size: 0,
                    })
                    .chain(listed.objects.iter().map(|m| Entry {
                        name: name(&m.location),
                        dir: false,
                        size: m.size,
                    }))
                    .collect()
            }
        };
        out.sort();
        Ok(out)
    }
}

/// The version an object was read or written at: what [`Store::replace`] is conditional on.
#[derive(Clone, Debug)]
pub struct Version(object_store::UpdateVersion);

impl Version {
    fn of(e_tag: Option<String>, version: Option<String>) -> Self {
        Version(object_store::UpdateVersion { e_tag, version })
    }
}

/// Conditional writes and whole-prefix listing: what a run's state kept in an object store
/// rests on (`nodes/src/state_home.rs`). Object stores only: a local directory is claimed with
/// `flock` instead (`stablehand_graph::ledger::RunState`).
impl Store {
    fn objects(&self, name: &str) -> Result<&Objects, DataError> {
        match self {
            Store::Objects(o) => Ok(o),
            Store::Local(d) => Err(DataError::Format {
                file: d.join(name).display().to_string(),
                why: "conditional writes are kept in object stores (a local directory is \
                      claimed with a file lock)"
                    .into(),
            }),
        }
    }

    /// Create `name` only where nothing is: one conditional PUT (`If-None-Match: *`), so of two
    /// writers racing, one creates it and the other is told it exists (`None`).
    pub fn create(&self, name: &str, bytes: &[u8]) -> Result<Option<Version>, DataError> {
        let o = self.objects(name)?;
        let opts = object_store::PutOptions::from(object_store::PutMode::Create);
        o.put_with(name, bytes, opts)
    }

    /// Replace `name` only while it is still at `version` (`None`: another writer has changed
    /// or removed it since).
    pub fn replace(
        &self,
        name: &str,
        bytes: &[u8],
        version: &Version,
    ) -> Result<Option<Version>, DataError> {
        let o = self.objects(name)?;
        let mode = object_store::PutMode::Update(version.0.clone());
        o.put_with(name, bytes, object_store::PutOptions::from(mode))
    }

    /// The bytes of `name` and the version they were read at (`None`: there is no such
    /// object), bounded as [`Store::get`] is.
    pub fn get_versioned(&self, name: &str) -> Result<Option<(Vec<u8>, Version)>, DataError> {
        self.objects(name)?.fetch(name)
    }

    /// Every object under the store (or under its child `under`), at any depth: names relative
    /// to the store, sorted.
    pub fn list_all(&self, under: Option<&str>) -> Result<Vec<String>, DataError> {
        use futures_util::TryStreamExt;
        let o = self.objects(under.unwrap_or(""))?;
        let prefix = under.map_or(o.prefix.clone(), |u| o.key(u));
        let found: Vec<_> =
            o.rt.block_on(o.store.list(Some(&prefix)).try_collect())
                .map_err(|e| o.error(under.unwrap_or(""), e))?;
        let mut names: Vec<String> = found
            .iter()
            .filter_map(|m| {
                let rest = m.location.prefix_match(&o.prefix)?;
                Some(
                    rest.map(|p| p.as_ref().to_string())
                        .collect::<Vec<_>>()
                        .join("/"),
                )
            })
            .collect();
        names.sort();
        Ok(names)
    }
}

/// Files a node writes locally and then puts into a store (reports, figures, a recording): in
/// the store's own directory when it is local (nothing to copy), else in a fresh temporary
/// directory, whose files [`Staging::publish`] uploads, each whole, and which is removed when
/// the staging is dropped.
pub struct Staging {
    store: Store,
    dir: PathBuf,
    temporary: bool,
}

impl Staging {
    /// A staging for `store`, which is checked ([`Store::check`]) first.
    pub fn new(store: Store) -> Result<Self, DataError> {
        store.check()?;
        if let Some(d) = store.local_dir() {
            let dir = d.to_path_buf();
            return Ok(Staging {
                store,
                dir,
                temporary: false,
            });
        }
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("stablehand-stage-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
        Ok(Staging {
            store,
            dir,
            temporary: true,
        })
    }

    /// The local directory to write into.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Bring the store's `name` into the staging directory, if it is there (a file a run goes
    /// on from, such as a status log); whether it was.
    pub fn fetch(&self, name: &str) -> Result<bool, DataError> {
        if !self.temporary || !self.store.exists(name)? {
            return Ok(self.dir.join(name).exists());
        }
        let bytes = self.store.get(name)?;
        crate::write_atomic(&self.dir.join(name), &bytes)?;
        Ok(true)
    }

    /// Put every file of the staging directory into the store (staged temporaries of
    /// `write_atomic` left out); nothing to do for a local store.
    pub fn publish(&self) -> Result<(), DataError> {
        if !self.temporary {
            return Ok(());
        }
        let mut names: Vec<String> = std::fs::read_dir(&self.dir)
            .map_err(|e| DataError::io(&self.dir, e))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_file())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !n.starts_with('.'))
            .collect();
        names.sort();
        for n in names {
            self.store.put_file(&n, &self.dir.join(&n))?;
        }
        Ok(())
    }

    /// Where the store is, as messages name it.
    pub fn location(&self) -> String {
        self.store.location()
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if self.temporary {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

impl Objects {
    fn open(url: &str, options: &[(&str, &str)]) -> Result<Self, DataError> {
        let url = url.trim_end_matches('/').to_string();
        let fail = |why: String| DataError::Format {
            file: url.clone(),
            why,
        };
        let parsed = reqwest::Url::parse(&url).map_err(|e| fail(format!("not a URL: {e}")))?;
        let (scheme, _) = object_store::ObjectStoreScheme::parse(&parsed)
            .map_err(|e| fail(format!("not an object store this build knows: {e}")))?;
        // The TLS of every HTTPS request: rustls on ring, installed once per process (a
        // provider already installed is kept). rustls flags ring for lacking post-quantum key
        // exchange; aws-lc, which has it, would compile C with cmake on every fresh build.
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        let retry = object_store::RetryConfig {
            retry_timeout: RETRY_TIMEOUT,
            max_retries: 16,
            backoff: object_store::BackoffConfig {
                init_backoff: Duration::from_millis(200),
                max_backoff: Duration::from_secs(5),
                base: 2.0,
            },
        };
        // Each store's builder: its credentials from the environment, then the URL and retries.
        // For S3, the AWS command line's shared files fill in what the environment leaves
        // out (`aws_profile`); the caller's options come last and win.
        let profile = match scheme {
            object_store::ObjectStoreScheme::AmazonS3 => {
                crate::aws_profile::options(|k| std::env::var(k).ok())
            }
            _ => Vec::new(),
        };
        let profile = profile.iter().map(|(k, v)| (*k, v.as_str()));
        let options: Vec<(&str, &str)> = profile.chain(options.iter().copied()).collect();
        macro_rules! build {
            ($builder:ty) => {{
                let mut b = <$builder>::from_env()
                    .with_url(url.as_str())
                    .with_retry(retry);
                for (key, value) in &options {
                    let key = key
                        .parse()
                        .map_err(|e| fail(format!("option '{key}': {e}")))?;
                    b = b.with_config(key, *value);
                }
                Arc::new(b.build().map_err(|e| fail(e.to_string()))?)
            }};
        }
        use object_store::ObjectStoreScheme as Scheme;
        let store: Arc<dyn ObjectStore> = match scheme {
            Scheme::AmazonS3 => build!(object_store::aws::AmazonS3Builder),
            Scheme::GoogleCloudStorage => build!(object_store::gcp::GoogleCloudStorageBuilder),
            Scheme::MicrosoftAzure => build!(object_store::azure::MicrosoftAzureBuilder),
            other => {
                return Err(fail(format!(
                    "{other:?} is not an object store for corpora and outputs (s3://, gs://, \
                     az:// are)"
                )));
            }
        };
        let (_, prefix) = object_store::parse_url(&parsed).map_err(|e| fail(e.to_string()))?;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| fail(format!("starting its client: {e}")))?;
        Ok(Objects {
            url,
            store,
            prefix,
            rt: Arc::new(rt),
        })
    }

    /// The object key of the child `name` ('/'-separated parts).
    fn key(&self, name: &str) -> ObjectPath {
        name.split('/')
            .filter(|p| !p.is_empty())
            .fold(self.prefix.clone(), |k, p| k.clone().join(p))
    }

    /// A store's error for the object `name`, naming its URL.
    fn error(&self, name: &str, e: object_store::Error) -> DataError {
        let location = match name {
            "" => self.url.clone(),
            n => format!("{}/{n}", self.url),
        };
        let text = e.to_string();
        let why = if text.contains("NoSuchBucket") {
            let bucket = self
                .url
                .splitn(4, '/')
                .take(3)
                .collect::<Vec<_>>()
                .join("/");
            format!("no such bucket: {bucket} ({text})")
        } else if [
            "AccessDenied",
            "InvalidAccessKeyId",
            "SignatureDoesNotMatch",
            "403 Forbidden",
        ]
        .iter()
        .any(|k| text.contains(k))
        {
            format!(
                "refused: the store does not accept the credentials it was given \
                 (AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY or the AWS profile, \
                 GOOGLE_SERVICE_ACCOUNT, AZURE_STORAGE_*) ({text})"
            )
        } else if let object_store::Error::NotFound { .. } = e {
            "no such object".to_string()
        } else {
            text
        };
        DataError::Store { location, why }
    }

    /// One GET of `name`: its bytes and version (`None`: no such object), bounded as every
    /// input file is (`read_file`) by the size the response gives before its body is read.
    fn fetch(&self, name: &str) -> Result<Option<(Vec<u8>, Version)>, DataError> {
        let max = crate::max_file_bytes();
        self.rt.block_on(async {
            let got = match self.store.get(&self.key(name)).await {
                Ok(g) => g,
                Err(object_store::Error::NotFound { .. }) => return Ok(None),
                Err(e) => return Err(self.error(name, e)),
            };
            if got.meta.size > max {
                return Err(DataError::Format {
                    file: format!("{}/{name}", self.url),
                    why: format!(
                        "{} bytes, more than the {max}-byte limit on one input file \
                         (--max-file-mb)",
                        got.meta.size
                    ),
                });
            }
            let version = Version::of(got.meta.e_tag.clone(), got.meta.version.clone());
            let bytes = got.bytes().await.map_err(|e| self.error(name, e))?;
            Ok(Some((bytes.to_vec(), version)))
        })
    }

    /// One PUT of `bytes` as `name` under `opts`: the new version, or `None` where its
    /// condition did not hold.
    fn put_with(
        &self,
        name: &str,
        bytes: &[u8],
        opts: object_store::PutOptions,
    ) -> Result<Option<Version>, DataError> {
        let payload = PutPayload::from(bytes::Bytes::copy_from_slice(bytes));
        match self
            .rt
            .block_on(self.store.put_opts(&self.key(name), payload, opts))
        {
            Ok(r) => Ok(Some(Version::of(r.e_tag, r.version))),
            Err(
                object_store::Error::AlreadyExists { .. }
                | object_store::Error::Precondition { .. }
                | object_store::Error::NotFound { .. },
            ) => Ok(None),
            Err(e) => Err(self.error(name, e)),
        }
    }

    /// Upload `parts` as the object `name`: one PUT for a single part, else a multipart upload
    /// ([`Objects::upload_parts`]).
    async fn upload<'a>(
        &self,
        name: &str,
        mut parts: impl ExactSizeIterator<Item = &'a [u8]>,
    ) -> Result<(), DataError> {
        if parts.len() > 1 {
            return self
                .upload_parts(name, || Ok(parts.next().map(<[u8]>::to_vec)))
                .await;
        }
        let body = parts.next().unwrap_or_default();
        let payload = PutPayload::from(bytes::Bytes::copy_from_slice(body));
        self.store
            .put(&self.key(name), payload)
            .await
            .map(|_| ())
            .map_err(|e| self.error(name, e))
    }

    /// A multipart upload of the parts `next` yields (until `None`), completed only when every
    /// part is up and aborted otherwise, so that nothing of it is visible and no part is left
    /// stored.
    async fn upload_parts(
        &self,
        name: &str,
        mut next: impl FnMut() -> Result<Option<Vec<u8>>, DataError>,
    ) -> Result<(), DataError> {
        let mut upload = self
            .store
            .put_multipart(&self.key(name))
            .await
            .map_err(|e| self.error(name, e))?;
        let sent: Result<(), DataError> = async {
            while let Some(part) = next()? {
                upload
                    .put_part(PutPayload::from(bytes::Bytes::from(part)))
                    .await
                    .map_err(|e| self.error(name, e))?;
            }
            upload.complete().await.map_err(|e| self.error(name, e))?;
            Ok(())
        }
        .await;
        if sent.is_err() {
            let _ = upload.abort().await;
        }
        sent
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_and_paths_are_told_apart() {
        assert!(is_url("s3://bucket/prefix"));
        assert!(is_url("gs://b"));
        assert!(is_url("az://container/p"));
        assert!(!is_url("out/demo"));
        assert!(!is_url("/abs/path"));
        assert!(!is_url("file:///tmp/x"));
        assert!(!is_url("weird dir://x"));
        assert!(
            matches!(Store::open("file:///tmp/x").unwrap(), Store::Local(p) if p == Path::new("/tmp/x"))
        );
    }

    #[test]
    fn a_local_store_puts_whole_files_and_lists_its_children() {
        let dir = std::env::temp_dir().join(format!("sh-store-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let s = Store::open(&dir.to_string_lossy()).unwrap();
        assert!(
            s.list(None).unwrap().is_empty(),
            "a missing directory has no children"
        );
        s.child("m").put("a.parquet", b"x").unwrap();
        s.put("top.json", b"{}").unwrap();
        assert!(s.child("m").exists("a.parquet").unwrap());
        assert!(!s.child("m").exists("b.parquet").unwrap());
        assert_eq!(s.child("m").get("a.parquet").unwrap(), b"x");
        let names: Vec<_> = s.list(None).unwrap();
        assert_eq!(
            names,
            vec![
                Entry {
                    name: "m".into(),
                    dir: true,
                    size: 0
                },
                Entry {
                    name: "top.json".into(),
                    dir: false,
                    size: 2
                }
            ]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_unknown_scheme_is_refused_with_its_url() {
        let e = Store::open("ftp://host/x").unwrap_err().to_string();
        assert!(e.starts_with("ftp://host/x: "), "{e}");
    }
}
