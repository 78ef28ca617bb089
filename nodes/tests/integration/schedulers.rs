//! The README's Slurm and Kubernetes examples, as written: the Kubernetes manifest validated
//! against the Kubernetes OpenAPI schema (the `kubernetes-validate` package, strict), its
//! container command run as an Indexed Job's pods would run it (its corpus and outputs in an
//! S3-compatible server the test starts), and the Slurm script run as each
//! task of a job array would (`SLURM_ARRAY_*` set): the array's tasks together write the whole
//! corpus.

use crate::bounded::Bounded;
use crate::objects::S3Server;
use crate::pipeline::scratch;
use std::path::Path;
use std::process::Command;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The fenced block of `lang` in the README whose first line starts with `first`.
fn readme_block(lang: &str, first: &str) -> String {
    let readme = std::fs::read_to_string(Path::new(ROOT).join("README.md")).unwrap();
    let fence = format!("```{lang}\n");
    readme
        .split(&fence)
        .skip(1)
        .filter_map(|b| b.split("\n```").next())
        .find(|b| b.starts_with(first))
        .unwrap_or_else(|| panic!("no {lang} block starting with {first:?} in the README"))
        .to_string()
}

/// `relabel.yaml` as the README describes it: `graph/infer.yaml` reading `${CORPUS}`.
fn relabel_graph(dir: &Path) {
    let infer = std::fs::read_to_string(Path::new(ROOT).join("graph/infer.yaml")).unwrap();
    let synth = r#"args: ["--synth", "${CLIPS:-24}", "--seed", "${SEED:-7}"]"#;
    assert!(infer.contains(synth), "graph/infer.yaml's source changed");
    let text = infer.replace(synth, r#"args: ["--clips", "${CORPUS}"]"#);
    std::fs::write(dir.join("relabel.yaml"), text).unwrap();
}

fn status(out: &Path, corpus: &Path) -> bool {
    Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["dataset", "status"])
        .arg(out.join("dataset"))
        .arg("--clips")
        .arg(corpus)
        .finish()
        .unwrap()
        .status
        .success()
}

#[test]
fn the_readmes_slurm_array_and_kubernetes_indexed_job_run_as_written() {
    let d = scratch("schedulers");
    let corpus = d.join("corpus");
    let synth = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["synth", "--clips", "3", "--seed", "5", "--out"])
        .arg(&corpus)
        .finish()
        .unwrap();
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );
    relabel_graph(&d);
    let bin = Path::new(env!("CARGO_BIN_EXE_stablehand"))
        .parent()
        .unwrap();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let weights = Path::new(ROOT).join("data/weights/small");

    // Slurm: each task of a 2-task array runs the script; after both, the corpus is complete.
    let script = readme_block("sh", "#!/bin/bash\n# Slurm");
    let out = d.join("slurm");
    let script = script
        .replace("/data/corpus", &corpus.display().to_string())
        .replace("/shared/relabel", &out.display().to_string())
        .replace(
            "relabel.yaml",
            &format!("relabel.yaml --set WEIGHTS={}", weights.display()),
        );
    std::fs::write(d.join("relabel.sh"), &script).unwrap();
    for task in 0..2 {
        assert!(!status(&out, &corpus), "complete before task {task}");
        let run = Command::new("bash")
            .arg(d.join("relabel.sh"))
            .current_dir(&d)
            .env("PATH", &path)
            .env("SLURM_ARRAY_TASK_ID", task.to_string())
            .env("SLURM_ARRAY_TASK_MIN", "0")
            .env("SLURM_ARRAY_TASK_COUNT", "2")
            .finish()
            .unwrap();
        let log = String::from_utf8_lossy(&run.stderr);
        assert!(run.status.success(), "task {task}:\n{log}");
        assert!(
            log.contains(&format!("shard {task}/2")),
            "task {task} ran unsharded:\n{log}"
        );
    }
    assert!(
        status(&out, &corpus),
        "the array's tasks left clips missing"
    );

    // Kubernetes: the manifest is a valid batch/v1 Job (strict: no unknown field), and its
    // container command, run with the pod's completion index, relabels that shard.
    let manifest = readme_block("yaml", "# Kubernetes");
    let file = d.join("job.yaml");
    std::fs::write(&file, &manifest).unwrap();
    let check = Command::new("kubernetes-validate")
        .args(["--strict", "--quiet"])
        .arg(&file)
        .finish()
        .expect("kubernetes-validate (tests/requirements.txt)");
    assert!(
        check.status.success(),
        "{}{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
    let job: serde_json::Value = yaml_serde::from_str(&manifest).unwrap();
    assert_eq!(job["spec"]["completionMode"], "Indexed");
    let command: Vec<String> = job["spec"]["template"]["spec"]["containers"][0]["command"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    let env_from = &job["spec"]["template"]["spec"]["containers"][0]["envFrom"][0];
    assert!(
        env_from["secretRef"]["name"].is_string(),
        "the credentials come from a Secret: {env_from}"
    );
    // Its command as written, buckets and all, against an S3-compatible server: the corpus put
    // there through the S3 API, each pod's shard into the one output prefix.
    let server = S3Server::start(&d.join("s3"), &["lab-corpora", "lab-relabel"]);
    let (corpus_url, out_url) = ("s3://lab-corpora/egocentric", "s3://lab-relabel/run-1");
    let bucket = server.store(corpus_url);
    for e in std::fs::read_dir(&corpus).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        bucket.put(&name, &std::fs::read(&p).unwrap()).unwrap();
    }
    let count = job["spec"]["completions"].as_u64().unwrap();
    assert!(
        command.contains(&count.to_string()),
        "the command's shard count is the Job's completions"
    );
    for url in [corpus_url, out_url] {
        assert!(command.iter().any(|a| a.ends_with(url)), "{command:?}");
    }
    let dataset = format!("{out_url}/dataset");
    let shard_clips = |k: u64| -> u64 {
        let mut c = Command::new(env!("CARGO_BIN_EXE_stablehand"));
        let o = server
            .env(&mut c)
            .args([
                "dataset", "status", &dataset, "--clips", corpus_url, "--json",
            ])
            .args(["--method", "stablehand", "--shard", &format!("{k}/{count}")])
            .finish()
            .unwrap();
        let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
        s["methods"]["stablehand"]["total"].as_u64().unwrap_or(0)
    };
    // The pods whose shards hold clips, and one whose shard holds none.
    let held: Vec<u64> = (0..count).filter(|&k| shard_clips(k) > 0).collect();
    assert_eq!(
        held.iter().map(|&k| shard_clips(k)).sum::<u64>(),
        3,
        "{held:?}"
    );
    let empty = (0..count).find(|k| !held.contains(k)).unwrap();
    for &index in held.iter().chain([&empty]) {
        let mut run = Command::new(&command[0]);
        let run = server
            .env(&mut run)
            .args(&command[1..])
            .args(["--set", &format!("WEIGHTS={}", weights.display())])
            .current_dir(&d)
            .env("PATH", &path)
            .env("JOB_COMPLETION_INDEX", index.to_string())
            .finish()
            .unwrap();
        let log = String::from_utf8_lossy(&run.stderr);
        assert!(run.status.success(), "index {index}:\n{log}");
        assert!(log.contains(&format!("shard {index}/{count}")), "{log}");
    }
    // Together the pods wrote the whole corpus into the one prefix.
    let mut c = Command::new(env!("CARGO_BIN_EXE_stablehand"));
    let status = server
        .env(&mut c)
        .args(["dataset", "status", &dataset, "--clips", corpus_url])
        .finish()
        .unwrap();
    assert!(
        status.status.success(),
        "{}{}",
        String::from_utf8_lossy(&status.stdout),
        String::from_utf8_lossy(&status.stderr)
    );
    std::fs::remove_dir_all(d).unwrap();
}
