//! Object storage, against a real S3-compatible server that the tests start: `s3s-fs` (from
//! crates.io), serving a directory over HTTP with SigV4 authentication, in this test process;
//! `stablehand` reaches it over TCP as it would reach AWS S3 (`AWS_ENDPOINT`). A graph writes its
//! dataset, report and recording as objects and a rerun skips what is there; `dataset status`
//! works on a prefix; a store that goes away mid-run is ridden out with every clip written once;
//! a missing bucket and wrong credentials fail with the object's URL and never the secret.

use crate::bounded::{Bounded, Start, Started};
use crate::pipeline::scratch;
use s3s::access::S3Access;
use s3s::dto::{AbortMultipartUploadInput, UploadPartInput};
use s3s::{S3Request, S3Result};
use stablehand_data::parquet_out::read_stored_clip;
use stablehand_data::store::Store;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
pub(crate) const KEY: &str = "stablehand-test";
/// The secret: no message may carry it.
pub(crate) const SECRET: &str = "s3cret-that-must-never-be-logged";

/// An S3-compatible server on 127.0.0.1 over the directory `root` (one subdirectory per
/// bucket), until killed or dropped.
pub(crate) struct S3Server {
    pub port: u16,
    root: PathBuf,
    rt: Option<tokio::runtime::Runtime>,
    /// When set, the server refuses the second part of every multipart upload and counts the
    /// aborts it is sent ([`RefuseSecondPart`]).
    refusing: Option<Arc<AtomicUsize>>,
}

/// A store that refuses a part: the second part of every multipart upload is denied (403, which
/// a client does not retry), and every AbortMultipartUpload request is counted.
struct RefuseSecondPart(Arc<AtomicUsize>);

#[async_trait::async_trait]
impl S3Access for RefuseSecondPart {
    async fn upload_part(&self, req: &mut S3Request<UploadPartInput>) -> S3Result<()> {
        if req.input.part_number == 2 {
            Err(s3s::s3_error!(AccessDenied, "the test refuses part 2"))
        } else {
            Ok(())
        }
    }

    async fn abort_multipart_upload(
        &self,
        _req: &mut S3Request<AbortMultipartUploadInput>,
    ) -> S3Result<()> {
        self.0.fetch_add(1, Ordering::SeqCst);
        Ok(())
    }
}

impl S3Server {
    /// A server with these buckets (empty).
    pub fn start(root: &Path, buckets: &[&str]) -> Self {
        Self::with_buckets(root, buckets, None)
    }

    /// A server that refuses the second part of every multipart upload; the counter is the
    /// number of aborts it has been sent.
    pub fn refusing_second_parts(root: &Path, buckets: &[&str]) -> (Self, Arc<AtomicUsize>) {
        let aborts = Arc::new(AtomicUsize::new(0));
        (
            Self::with_buckets(root, buckets, Some(aborts.clone())),
            aborts,
        )
    }

    fn with_buckets(root: &Path, buckets: &[&str], refusing: Option<Arc<AtomicUsize>>) -> Self {
        for b in buckets {
            std::fs::create_dir_all(root.join(b)).unwrap();
        }
        Self::on_port(root, 0, refusing)
    }

    fn on_port(root: &Path, port: u16, refusing: Option<Arc<AtomicUsize>>) -> Self {
        use hyper_util::rt::{TokioExecutor, TokioIo};
        use hyper_util::server::conn::auto::Builder;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let listener = rt
            .block_on(tokio::net::TcpListener::bind(("127.0.0.1", port)))
            .unwrap();
        let port = listener.local_addr().unwrap().port();
        let mut service =
            s3s::service::S3ServiceBuilder::new(s3s_fs::FileSystem::new(root).unwrap());
        service.set_auth(s3s::auth::SimpleAuth::from_single(KEY, SECRET));
        if let Some(aborts) = &refusing {
            service.set_access(RefuseSecondPart(aborts.clone()));
        }
        let service = service.build();
        rt.spawn(async move {
            let http = Builder::new(TokioExecutor::new());
            loop {
                let Ok((socket, _)) = listener.accept().await else {
                    continue;
                };
                let conn = http
                    .serve_connection(TokioIo::new(socket), service.clone())
                    .into_owned();
                tokio::spawn(async move {
                    let _ = conn.await;
                });
            }
        });
        S3Server {
            port,
            root: root.to_path_buf(),
            rt: Some(rt),
            refusing,
        }
    }

    /// Stop at once: the listener closes, connections in flight are cut.
    pub fn kill(&mut self) {
        if let Some(rt) = self.rt.take() {
            rt.shutdown_background();
        }
    }

    /// Start again on the same port, over the same directory.
    pub fn restart(&mut self) {
        self.kill();
        *self = Self::on_port(&self.root.clone(), self.port, self.refusing.clone());
    }

    /// `cmd` with the credentials and endpoint of this server, as a pod would have them.
    pub fn env<'a>(&self, cmd: &'a mut Command) -> &'a mut Command {
        self.env_with_secret(cmd, SECRET)
    }

    pub fn env_with_secret<'a>(&self, cmd: &'a mut Command, secret: &str) -> &'a mut Command {
        cmd.env("AWS_ACCESS_KEY_ID", KEY)
            .env("AWS_SECRET_ACCESS_KEY", secret)
            .env("AWS_ENDPOINT", format!("http://127.0.0.1:{}", self.port))
            .env("AWS_ALLOW_HTTP", "true")
            .env("AWS_REGION", "us-east-1")
    }

    /// A client of this server for `url`, in this process (configured directly: the tests'
    /// threads share one environment).
    pub fn store(&self, url: &str) -> Store {
        let endpoint = format!("http://127.0.0.1:{}", self.port);
        let options = [
            ("aws_access_key_id", KEY),
            ("aws_secret_access_key", SECRET),
            ("aws_endpoint", endpoint.as_str()),
            ("aws_allow_http", "true"),
            ("aws_region", "us-east-1"),
        ];
        Store::open_with(url, &options).unwrap()
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        self.kill();
    }
}

fn stablehand(server: &S3Server) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stablehand"));
    c.current_dir(ROOT);
    server.env(&mut c);
    c
}

fn infer(server: &S3Server, state: &Path, out: &str, clips: usize) -> Command {
    let mut c = stablehand(server);
    c.args(["run", "graph/infer.yaml", "--state"])
        .arg(state)
        .args(["--set", &format!("CLIPS={clips}")])
        .args(["--set", "STEPS=2"])
        .args(["--set", &format!("OUT={out}")]);
    c
}

fn log(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The names under `url`.
fn names(server: &S3Server, url: &str) -> Vec<String> {
    server
        .store(url)
        .list(None)
        .unwrap()
        .into_iter()
        .map(|e| e.name)
        .collect()
}

#[test]
fn a_run_writes_its_dataset_report_and_recording_as_objects_and_a_rerun_skips_them() {
    let d = scratch("objects");
    let server = S3Server::start(&d.join("s3"), &["relabel"]);
    let out = "s3://relabel/run";
    let run = infer(&server, &d.join("state"), out, 2).finish().unwrap();
    let text = log(&run);
    assert!(run.status.success(), "{text}");
    assert!(!text.contains(SECRET), "the secret was logged:\n{text}");

    // Exactly the outputs, each whole: the dataset per method and clip, the report, the
    // recording — no staged or partial object beside them.
    let top = names(&server, out);
    for want in [
        "dataset",
        "metrics.json",
        "report.md",
        "run.mcap",
        "clips.jsonl",
    ] {
        assert!(top.contains(&want.to_string()), "{want} missing: {top:?}");
    }
    assert!(top.iter().all(|n| !n.starts_with('.')), "{top:?}");
    let methods = names(&server, &format!("{out}/dataset"));
    assert_eq!(methods, ["slam_projection", "stablehand"]);
    let clips: Vec<String> = (0..2)
        .map(|i| stablehand_synth::clip_id(7, i) + ".parquet")
        .collect();
    for m in &methods {
        let prefix = format!("{out}/dataset/{m}");
        assert_eq!(names(&server, &prefix), clips, "{m}");
        let store = server.store(&prefix);
        for c in &clips {
            let rows = read_stored_clip(&store, c).unwrap();
            assert!(!rows.is_empty() && rows.len().is_multiple_of(2), "{m}/{c}");
            assert!(
                rows.iter()
                    .all(|r| r.method == *m && r.clip_id == c[..c.len() - 8])
            );
        }
    }
    let store = server.store(out);
    let metrics: serde_json::Value =
        serde_json::from_slice(&store.get("metrics.json").unwrap()).unwrap();
    assert!(
        metrics["methods"].is_object() || metrics["methods"].is_array(),
        "{metrics}"
    );
    let mcap = store.get("run.mcap").unwrap();
    let rec = stablehand_data::recording::read_bytes(&mcap, Path::new("run.mcap")).unwrap();
    assert!(
        rec.batches.contains_key("sampler/motion"),
        "{:?}",
        rec.channels
    );

    // pyarrow reads the dataset straight from the store, as a lab's analysis would.
    let py = format!(
        "import pyarrow.fs as fs, pyarrow.parquet as pq\n\
         s3 = fs.S3FileSystem(access_key='{KEY}', secret_key='{SECRET}', \
         endpoint_override='http://127.0.0.1:{}', scheme='http', region='us-east-1')\n\
         t = pq.read_table('relabel/run/dataset/stablehand/{}', filesystem=s3)\n\
         print(t.num_rows, t.column('method')[0])\n",
        server.port, clips[0]
    );
    let read = Command::new("python3").args(["-c", &py]).finish().unwrap();
    assert!(read.status.success(), "{}", log(&read));
    let rows = read_stored_clip(
        &server.store(&format!("{out}/dataset/stablehand")),
        &clips[0],
    )
    .unwrap()
    .len();
    assert_eq!(
        String::from_utf8_lossy(&read.stdout).trim(),
        format!("{rows} stablehand")
    );

    // `dataset status` on the prefix: complete.
    let status = stablehand(&server)
        .args([
            "dataset",
            "status",
            &format!("{out}/dataset"),
            "--synth",
            "2",
            "--json",
        ])
        .finish()
        .unwrap();
    assert!(status.status.success(), "{}", log(&status));
    let s: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(s["methods"]["stablehand"]["done"], 2, "{s}");

    // A fresh run of the same command finds every clip there and writes none again.
    let again = infer(&server, &d.join("state"), out, 2)
        .arg("--fresh")
        .finish()
        .unwrap();
    let text = log(&again);
    assert!(again.status.success(), "{text}");
    assert!(
        text.contains("0 clip file(s) written, 4 already present"),
        "{text}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn a_store_that_goes_away_mid_run_is_ridden_out_and_every_clip_is_written_once() {
    let d = scratch("objects-outage");
    let mut server = S3Server::start(&d.join("s3"), &["relabel"]);
    let out = "s3://relabel/outage";
    let child = infer(&server, &d.join("state"), out, 4)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The first clip file on the server's disk: the writer is mid-run. Then the store is gone
    // for 3 s (requests refused, those in flight cut).
    let first = d.join("s3/relabel/outage/dataset/stablehand");
    let t0 = std::time::Instant::now();
    while std::fs::read_dir(&first).map_or(true, |mut e| e.next().is_none()) {
        assert!(t0.elapsed().as_secs() < 240, "no clip written in 4 min");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    server.kill();
    std::thread::sleep(std::time::Duration::from_secs(3));
    server.restart();
    let run = child.finish().unwrap();
    let text = log(&run);
    assert!(run.status.success(), "{text}");
    for m in ["stablehand", "slam_projection"] {
        let prefix = format!("{out}/dataset/{m}");
        let got = names(&server, &prefix);
        let want: Vec<String> = (0..4)
            .map(|i| stablehand_synth::clip_id(7, i) + ".parquet")
            .collect();
        assert_eq!(got, want, "{m}: every clip once\n{text}");
        let store = server.store(&prefix);
        for c in &want {
            assert!(!read_stored_clip(&store, c).unwrap().is_empty(), "{m}/{c}");
        }
    }
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn a_missing_bucket_and_wrong_credentials_fail_naming_the_object_never_the_secret() {
    let d = scratch("objects-errors");
    let server = S3Server::start(&d.join("s3"), &["relabel"]);
    // Wrong credentials: refused, the prefix named, the (wrong) secret nowhere.
    let wrong = "not-the-secret-either";
    let mut c = Command::new(env!("CARGO_BIN_EXE_stablehand"));
    server.env_with_secret(&mut c, wrong);
    let status = c
        .args([
            "dataset",
            "status",
            "s3://relabel/run/dataset",
            "--synth",
            "2",
        ])
        .finish()
        .unwrap();
    let text = log(&status);
    assert!(!status.status.success(), "{text}");
    assert!(
        text.contains("s3://relabel/run/dataset") && text.contains("credentials"),
        "{text}"
    );
    assert!(!text.contains(wrong) && !text.contains(SECRET), "{text}");

    // A missing bucket: the writers say so before anything is computed, and the run fails.
    let run = infer(&server, &d.join("state"), "s3://no-such-bucket/run", 1)
        .finish()
        .unwrap();
    let text = log(&run);
    assert!(!run.status.success(), "{text}");
    assert!(
        text.contains("s3://no-such-bucket/run")
            && text.contains(": no such bucket: s3://no-such-bucket "),
        "{text}"
    );
    assert!(!text.contains(SECRET), "{text}");
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn release_caches_read_from_an_object_store_give_the_dataset_that_the_same_caches_on_disk_give() {
    let d = scratch("objects-release");
    let local = d.join("release");
    let script = Path::new(ROOT).join("tests/python/make_release_clip.py");
    for i in 0..2 {
        let args = [format!("clip-{i:06}"), "16".into(), (i + 3).to_string()];
        let made = Command::new("python3")
            .arg(&script)
            .arg(&local)
            .args(&args)
            .args(["12", "8"])
            .finish()
            .unwrap();
        assert!(made.status.success(), "{}", log(&made));
    }
    let server = S3Server::start(&d.join("s3"), &["corpora"]);
    let bucket = server.store("s3://corpora/release");
    for sub in std::fs::read_dir(&local).unwrap() {
        let sub = sub.unwrap().path();
        for f in std::fs::read_dir(&sub).unwrap() {
            let f = f.unwrap().path();
            let name = format!(
                "{}/{}",
                sub.file_name().unwrap().to_string_lossy(),
                f.file_name().unwrap().to_string_lossy()
            );
            bucket.put(&name, &std::fs::read(&f).unwrap()).unwrap();
        }
    }
    let infer = std::fs::read_to_string(Path::new(ROOT).join("graph/infer.yaml")).unwrap();
    let synth = r#"args: ["--synth", "${CLIPS:-24}", "--seed", "${SEED:-7}"]"#;
    assert!(infer.contains(synth), "graph/infer.yaml's source changed");
    let graph = d.join("relabel.yaml");
    std::fs::write(
        &graph,
        infer.replace(synth, r#"args: ["--release", "${CORPUS}"]"#),
    )
    .unwrap();
    let run = |corpus: &str, out: &Path| {
        let o = stablehand(&server)
            .arg("run")
            .arg(&graph)
            .args(["--set", &format!("CORPUS={corpus}"), "--set", "STEPS=2"])
            .args(["--set", &format!("OUT={}", out.display())])
            .args(["--state"])
            .arg(out.join("state"))
            .finish()
            .unwrap();
        assert!(o.status.success(), "{corpus}:\n{}", log(&o));
    };
    run("s3://corpora/release", &d.join("from-s3"));
    run(&local.display().to_string(), &d.join("from-disk"));
    for m in ["stablehand", "slam_projection"] {
        for i in 0..2 {
            let file = format!("dataset/{m}/clip-{i:06}.parquet");
            let read = |dir: &str| {
                let mut rows =
                    stablehand_data::parquet_out::read_clip(&d.join(dir).join(&file)).unwrap();
                rows.iter_mut().for_each(|r| r.run_id.clear());
                rows
            };
            let (a, b) = (read("from-s3"), read("from-disk"));
            assert!(!a.is_empty(), "{file}");
            assert_eq!(a, b, "{file}: the store's caches read as the disk's");
        }
    }
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn a_file_larger_than_a_part_goes_up_in_parts_and_comes_back_whole() {
    let d = scratch("objects-multipart");
    let server = S3Server::start(&d.join("s3"), &["rec"]);
    // 40 MiB: three parts of a multipart upload (16, 16, 8 MiB), bytes that differ per part.
    let bytes: Vec<u8> = (0..40u32 << 20).map(|i| (i ^ (i >> 13)) as u8).collect();
    let file = d.join("big.mcap");
    std::fs::write(&file, &bytes).unwrap();
    let store = server.store("s3://rec/run");
    store.put_file("run.mcap", &file).unwrap();
    assert_eq!(names(&server, "s3://rec/run"), ["run.mcap"]);
    assert!(
        store.get("run.mcap").unwrap() == bytes,
        "the object is the file"
    );
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn a_multipart_upload_whose_part_is_refused_is_aborted_and_leaves_nothing_stored() {
    let d = scratch("objects-multipart-abort");
    let root = d.join("s3");
    let (server, aborts) = S3Server::refusing_second_parts(&root, &["rec"]);
    // 33 MiB: parts of 16, 16 and 1 MiB; the server refuses the second.
    let file = d.join("big.mcap");
    std::fs::write(&file, vec![7u8; 33 << 20]).unwrap();
    let store = server.store("s3://rec/run");
    let err = store.put_file("run.mcap", &file).unwrap_err().to_string();
    assert!(
        err.contains("s3://rec/run/run.mcap"),
        "the error names the object: {err}"
    );
    assert!(!err.contains(SECRET), "{err}");
    assert_eq!(
        aborts.load(Ordering::SeqCst),
        1,
        "the upload was aborted once"
    );
    assert!(
        names(&server, "s3://rec/run").is_empty(),
        "no object is visible"
    );
    // s3s-fs keeps an upload's parts and metadata as `.upload_id-…` files beside the buckets:
    // after the abort none is left.
    let left: Vec<String> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".upload_id-"))
        .collect();
    assert!(left.is_empty(), "parts left stored: {left:?}");
    // The same store takes a single-PUT object: only the refused upload failed.
    store.put("small.json", b"{}").unwrap();
    assert_eq!(names(&server, "s3://rec/run"), ["small.json"]);
    std::fs::remove_dir_all(d).unwrap();
}

/// A launcher of `graph/infer.yaml` writing to `out` as a pod would run it, started: from its
/// own working directory `pod` (so its local state is its own), with the run's state in the
/// store by default and a lease of 4 s.
fn start_pod(server: &S3Server, pod: &Path, out: &str, clips: usize) -> Started {
    std::fs::create_dir_all(pod).unwrap();
    let mut c = stablehand(server);
    c.current_dir(pod)
        .env("STABLEHAND_LEASE_S", "4")
        .args(["run", &format!("{ROOT}/graph/infer.yaml")])
        .args(["--set", &format!("CLIPS={clips}")])
        .args(["--set", "STEPS=2"])
        .args(["--set", &format!("WEIGHTS={ROOT}/data/weights/small")])
        .args(["--set", &format!("OUT={out}")])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .start()
}

/// Names under `out`'s run-state prefix (`.stablehand/runs`), at any depth.
fn run_state(server: &S3Server, out: &str) -> Vec<String> {
    server
        .store(&format!("{out}/.stablehand/runs"))
        .list_all(None)
        .unwrap()
}

/// Wait until the ledger of every sink in `sinks` has a segment in the store (each has finished
/// a clip), `launcher` still running; then hand it back.
fn wait_for_ledgers(
    server: &S3Server,
    out: &str,
    mut launcher: Started,
    sinks: &[&str],
) -> Started {
    let t0 = std::time::Instant::now();
    while !sinks.iter().all(|sink| {
        run_state(server, out)
            .iter()
            .any(|n| n.contains(&format!("/ledgers/{sink}/")))
    }) {
        if !launcher.running() {
            panic!("the launcher ended first:\n{}", log(&launcher.finish()));
        }
        assert!(
            t0.elapsed().as_secs() < 300,
            "no ledger in the store in 5 min"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    launcher
}

/// The run to `out` came out complete, once: one object per clip and method, the metrics and a
/// status row of every clip, and no run state left.
fn assert_complete_once(server: &S3Server, out: &str, clips: usize, log: &str) {
    for m in ["stablehand", "slam_projection"] {
        let want: Vec<String> = (0..clips)
            .map(|i| stablehand_synth::clip_id(7, i) + ".parquet")
            .collect();
        assert_eq!(
            names(server, &format!("{out}/dataset/{m}")),
            want,
            "{m}\n{log}"
        );
    }
    let store = server.store(out);
    let metrics: serde_json::Value =
        serde_json::from_slice(&store.get("metrics.json").unwrap()).unwrap();
    assert_eq!(
        metrics["methods"]["slam_projection"]["clips"], clips,
        "{metrics}"
    );
    let status = String::from_utf8(store.get("clips.jsonl").unwrap()).unwrap();
    assert_eq!(
        status.lines().count(),
        clips,
        "one status row per clip:\n{status}"
    );
    assert_eq!(
        run_state(server, out),
        Vec::<String>::new(),
        "a finished run leaves no state"
    );
}

/// Issue 36: the run's state goes to the object store beside its outputs, leased to one
/// launcher. While the first launcher runs, a second (another working directory: another pod)
/// is refused, naming the first one's pid. Once the first is killed with `kill -9` its lease is
/// stale at once (its process is gone from this host; from another host, after the lease
/// time: the next test), and the second takes the run over and resumes it — the finished clips
/// are not sent again — to exactly one object per clip and method, metrics of every clip, and
/// no run state left.
#[test]
fn a_pod_killed_mid_run_is_resumed_from_the_store_by_another_once_its_lease_is_stale() {
    let d = scratch("objects-lease");
    let server = S3Server::start(&d.join("s3"), &["relabel"]);
    let (out, clips) = ("s3://relabel/lease", 6);
    let pod_a = start_pod(&server, &d.join("pod-a"), out, clips);
    // Both ledger sinks' first finished clip is in the store: the run is mid-way.
    let first = wait_for_ledgers(&server, out, pod_a, &["parquet", "metrics"]);
    let pid = first.id();
    let refused = start_pod(&server, &d.join("pod-b"), out, clips).finish();
    let text = log(&refused);
    assert!(!refused.status.success(), "{text}");
    assert!(
        text.contains("another launcher holds this run") && text.contains(&format!("pid {pid} ")),
        "{text}"
    );
    assert!(!text.contains(SECRET), "the secret was logged:\n{text}");

    // SAFETY: plain syscall on the launcher this test started.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
    let killed = log(&first.finish());
    assert!(
        killed.contains("run state kept in s3://relabel/lease/.stablehand/runs/infer-"),
        "{killed}"
    );
    let resumed = start_pod(&server, &d.join("pod-b"), out, clips).finish();
    let text = log(&resumed);
    assert!(resumed.status.success(), "{text}");
    assert!(
        text.contains(&format!("taking the run over from pid {pid} ")),
        "{text}"
    );
    assert!(text.contains("finished already: not sent again"), "{text}");
    assert_complete_once(&server, out, clips, &text);
    std::fs::remove_dir_all(d).unwrap();
}

/// The launcher `pid` and its nodes (its children).
fn process_tree(pid: u32) -> Vec<i32> {
    let children = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter(|p| {
            std::fs::read_to_string(format!("/proc/{p}/stat")).is_ok_and(|s| {
                // pid (comm) state ppid …: the fields after the command's closing parenthesis.
                s.rsplit_once(')')
                    .and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse::<u32>().ok())
                    == Some(pid)
            })
        });
    std::iter::once(pid as i32).chain(children).collect()
}

/// Issue 36: a launcher whose machine stops (every process of the run paused, as a suspended VM
/// or a partitioned host is) past its lease loses the run to a launcher on another machine;
/// when it wakes, it finds its lease taken, says by whom, stops its nodes and keeps its hands
/// off the run state, and the new launcher finishes the run to exactly one object per clip.
#[test]
fn a_paused_pod_whose_lease_was_taken_over_stops_when_it_wakes_and_the_run_completes_once() {
    let d = scratch("objects-lost-lease");
    let server = S3Server::start(&d.join("s3"), &["relabel"]);
    let (out, clips) = ("s3://relabel/paused", 16);
    let pod_a = start_pod(&server, &d.join("pod-a"), out, clips);
    let first = wait_for_ledgers(&server, out, pod_a, &["parquet"]);
    let paused = process_tree(first.id());
    let written = names(&server, &format!("{out}/dataset/stablehand")).len();
    assert!(
        written < clips / 2,
        "paused mid-run: {written} of {clips} clips written"
    );
    assert!(paused.len() > 3, "the launcher and its nodes: {paused:?}");
    for p in &paused {
        // SAFETY: plain syscalls on processes of the run this test started.
        unsafe { libc::kill(*p, libc::SIGSTOP) };
    }
    std::thread::sleep(std::time::Duration::from_secs(5));
    let mut second = start_pod(&server, &d.join("pod-b"), out, clips);
    // The second launcher holds the lease: it has taken the run over.
    let lease = run_state(&server, out)
        .into_iter()
        .find(|n| n.ends_with("launcher.lease"))
        .expect("the first launcher's lease is in the store");
    let lease_store = server.store(&format!("{out}/.stablehand/runs"));
    let (second_pid, mine) = (second.id(), format!("pid {} ", second.id()));
    let held_by_second = || {
        lease_store.get(&lease).is_ok_and(|b| {
            serde_json::from_slice::<serde_json::Value>(&b).is_ok_and(|v| v["pid"] == second_pid)
        })
    };
    let t0 = std::time::Instant::now();
    while !held_by_second() {
        assert!(second.running(), "{}", log(&second.finish()));
        assert!(
            t0.elapsed().as_secs() < 60,
            "the second launcher took no lease"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    for p in &paused {
        // SAFETY: as above.
        unsafe { libc::kill(*p, libc::SIGCONT) };
    }
    let woke = first.finish();
    let text = log(&woke);
    assert!(!woke.status.success(), "{text}");
    assert!(
        text.contains(&format!("this run was taken over by {mine}"))
            && text.contains("another launcher has taken this run over"),
        "{text}"
    );
    let done = second.finish();
    let text = log(&done);
    assert!(done.status.success(), "{text}");
    assert_complete_once(&server, out, clips, &text);
    std::fs::remove_dir_all(d).unwrap();
}

/// Credentials, region and endpoint from the AWS command line's profile (`aws configure`, a
/// named profile in `~/.aws/credentials` and `~/.aws/config`), none in the environment: the run
/// writes its dataset, and the secret is never logged. A profile with the wrong secret is
/// refused naming the prefix.
#[test]
fn a_run_takes_its_credentials_from_the_aws_profile_when_the_environment_names_none() {
    let d = scratch("objects-profile");
    let server = S3Server::start(&d.join("s3"), &["relabel"]);
    let home = d.join("home");
    std::fs::create_dir_all(home.join(".aws")).unwrap();
    let profile = |secret: &str| {
        std::fs::write(
            home.join(".aws/credentials"),
            format!(
                "[default]\naws_access_key_id = nobody\naws_secret_access_key = nothing\n\n\
                 [lab]\naws_access_key_id = {KEY}\naws_secret_access_key = {secret}\n"
            ),
        )
        .unwrap();
        std::fs::write(
            home.join(".aws/config"),
            format!(
                "[profile lab]\nregion = us-east-1\nendpoint_url = http://127.0.0.1:{}\n",
                server.port
            ),
        )
        .unwrap();
    };
    let run = || {
        let mut c = infer(&server, &d.join("state"), "s3://relabel/profile", 1);
        for var in [
            "AWS_ACCESS_KEY_ID",
            "AWS_SECRET_ACCESS_KEY",
            "AWS_SESSION_TOKEN",
            "AWS_TOKEN",
            "AWS_ENDPOINT",
            "AWS_ENDPOINT_URL",
            "AWS_REGION",
            "AWS_DEFAULT_REGION",
            "AWS_PROFILE",
            "AWS_SHARED_CREDENTIALS_FILE",
            "AWS_CONFIG_FILE",
        ] {
            c.env_remove(var);
        }
        c.env("HOME", &home)
            .env("AWS_PROFILE", "lab")
            .finish()
            .unwrap()
    };
    profile(SECRET);
    let ok = run();
    let text = log(&ok);
    assert!(ok.status.success(), "{text}");
    assert!(!text.contains(SECRET), "the secret was logged:\n{text}");
    assert_eq!(
        names(&server, "s3://relabel/profile/dataset/stablehand"),
        [stablehand_synth::clip_id(7, 0) + ".parquet"]
    );
    let wrong = "not-the-lab-secret";
    profile(wrong);
    let refused = run();
    let text = log(&refused);
    assert!(!refused.status.success(), "{text}");
    assert!(
        text.contains("s3://relabel/profile") && text.contains("credentials"),
        "{text}"
    );
    assert!(!text.contains(wrong), "{text}");
    std::fs::remove_dir_all(d).unwrap();
}
