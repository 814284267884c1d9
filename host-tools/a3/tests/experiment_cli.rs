//! `a3 experiment` end to end on tiny synthetic sweeps (seconds each): the local
//! executor, status and report, a SIGKILLed job resuming to the uninterrupted
//! run's bits, a finished job never re-run, and the Slurm executor against fake
//! `sbatch`/`squeue`/`sacct` scripts (and, with `A3_SLURM=1`, a real single-node
//! Slurm started by `scripts/slurm-local.sh start`).
use a3rnn_train::checkpoint::Checkpoint;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const A3: &str = env!("CARGO_BIN_EXE_a3");

const TINY: &str = r#"
name = "tiny"
variants = ["a3rnn", "a2rnn"]
seeds = [0, 1]
epochs = 2
batch = 2
ckpt_every = 1
[data]
synthetic = { episodes = 4, ticks = 10, seed = 1 }
"#;

fn write_spec(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("spec.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn a3(args: &[&str]) -> Output {
    a3_env(args, &[])
}

fn a3_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(A3);
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn status_json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&ok(&a3(&[
        "experiment",
        "status",
        dir.to_str().unwrap(),
        "--json",
    ])))
    .unwrap()
}

fn job_dirs(out: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(out.join("jobs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

#[test]
fn a_tiny_local_sweep_completes_reports_and_is_not_rerun() {
    let t = tempfile::tempdir().unwrap();
    let spec = write_spec(t.path(), TINY);
    let out = t.path().join("out");
    let (s, o) = (spec.to_str().unwrap(), out.to_str().unwrap());
    let text = ok(&a3(&["experiment", "run", s, "--out", o, "--jobs", "2"]));
    assert!(
        text.contains("4 jobs done (4 this run, 0 done before)"),
        "{text}"
    );
    let st = status_json(&out);
    assert_eq!(st["counts"]["done"], 4, "{st}");
    let jobs = st["jobs"].as_array().unwrap();
    assert_eq!(
        jobs[0]["id"]
            .as_str()
            .unwrap()
            .split('-')
            .take(2)
            .collect::<Vec<_>>(),
        ["a3rnn", "s0"]
    );
    assert_eq!(jobs[3]["variant"], "a2rnn");
    for j in job_dirs(&out) {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(j.join("result.json")).unwrap()).unwrap();
        assert_eq!(r["epochs"], 2);
        assert!(r["loss"]["total"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["wall_seconds"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["cpu_seconds"].as_f64().unwrap() >= 0.0, "{r}");
        assert!(r["attn"]["td_px_dist"].as_f64().is_some(), "{r}");
    }

    let printed = ok(&a3(&["experiment", "report", o]));
    assert!(printed.contains("report.md"), "{printed}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| a3rnn | 1 | done | 2 |"), "{md}");
    assert!(md.contains("core-hours over 4 finished jobs"), "{md}");
    assert!(
        md.contains("![a2rnn loss curves](report/a2rnn.png)"),
        "{md}"
    );
    for v in ["a3rnn", "a2rnn"] {
        let img = image::open(out.join(format!("report/{v}.png"))).unwrap();
        assert!(img.width() > 0);
    }

    // A second run of the same spec runs nothing: every result.json and checkpoint
    // stays byte for byte.
    let before: Vec<(Vec<u8>, Vec<u8>)> = job_dirs(&out)
        .iter()
        .map(|j| {
            (
                std::fs::read(j.join("result.json")).unwrap(),
                std::fs::read(j.join("ckpt.safetensors")).unwrap(),
            )
        })
        .collect();
    let text = ok(&a3(&["experiment", "run", s, "--out", o]));
    assert!(text.contains("(0 this run, 4 done before)"), "{text}");
    let job = a3(&["experiment", "job", o, "--index", "2"]);
    ok(&job);
    assert!(String::from_utf8_lossy(&job.stderr).contains("done already"));
    let after: Vec<(Vec<u8>, Vec<u8>)> = job_dirs(&out)
        .iter()
        .map(|j| {
            (
                std::fs::read(j.join("result.json")).unwrap(),
                std::fs::read(j.join("ckpt.safetensors")).unwrap(),
            )
        })
        .collect();
    assert!(before == after, "a finished job was re-run");

    // Another spec into the same folder is refused, the difference named.
    let spec2 = t.path().join("other.toml");
    std::fs::write(&spec2, TINY.replace("epochs = 2", "epochs = 3")).unwrap();
    let o2 = a3(&["experiment", "run", spec2.to_str().unwrap(), "--out", o]);
    assert!(!o2.status.success());
    let err = String::from_utf8_lossy(&o2.stderr);
    assert!(
        err.contains("holds another sweep") && err.contains("epochs: 2 vs 3"),
        "{err}"
    );
    // A bad index names the range.
    let bad = a3(&["experiment", "job", o, "--index", "4"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--index 4: this sweep has jobs 0..=3"));
}

const LONGER: &str = r#"
name = "kill"
variants = ["a3rnn"]
seeds = [3, 4]
epochs = 14
batch = 2
ckpt_every = 1
[data]
synthetic = { episodes = 8, ticks = 20, seed = 2 }
"#;

fn bits(c: &Checkpoint) -> Vec<Vec<u32>> {
    c.params
        .values
        .iter()
        .map(|v| v.iter().map(|x| x.to_bits()).collect())
        .collect()
}

fn logged_epochs(jd: &Path) -> usize {
    std::fs::read_to_string(jd.join("losses.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

#[test]
fn a_job_killed_mid_run_resumes_to_the_uninterrupted_runs_bits() {
    let t = tempfile::tempdir().unwrap();
    let spec = write_spec(t.path(), LONGER);
    let full = t.path().join("full");
    let cut = t.path().join("cut");
    let s = spec.to_str().unwrap();
    ok(&a3(&[
        "experiment",
        "run",
        s,
        "--out",
        full.to_str().unwrap(),
        "--jobs",
        "2",
    ]));

    // The same sweep again; job 0's process is SIGKILLed once it has checkpointed
    // a few epochs. Job 1 runs on and finishes; the executor reports job 0.
    let mut run = Command::new(A3)
        .args([
            "experiment",
            "run",
            s,
            "--out",
            cut.to_str().unwrap(),
            "--jobs",
            "2",
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let jd = loop {
        let jd = cut.join("tasks/0");
        if logged_epochs(&jd) >= 3 && jd.join("ckpt.safetensors").exists() {
            break jd.canonicalize().unwrap();
        }
        assert!(
            run.try_wait().unwrap().is_none(),
            "the sweep ended before job 0 could be killed"
        );
        assert!(t0.elapsed() < Duration::from_secs(120), "no epoch in 120 s");
        std::thread::sleep(Duration::from_millis(10));
    };
    let attempt: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(jd.join("attempt.json")).unwrap()).unwrap();
    let pid = attempt["pid"].to_string();
    assert!(Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .unwrap()
        .success());
    let o = run.wait_with_output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("1 of 2 jobs failed") && err.contains("killed by a signal"),
        "{err}"
    );
    assert!(
        !jd.join("result.json").exists(),
        "killed after it finished: the test proves nothing"
    );
    assert!(
        cut.join("tasks/1/result.json").exists(),
        "the other job was taken down"
    );
    let st = status_json(&cut);
    assert_eq!(st["jobs"][0]["state"], "failed", "{st}");
    assert_eq!(st["jobs"][1]["state"], "done", "{st}");
    let killed_at = Checkpoint::load(&jd.join("ckpt.safetensors"))
        .unwrap()
        .epoch;
    assert!((1..14).contains(&killed_at), "{killed_at}");
    let other = std::fs::read(cut.join("tasks/1/result.json")).unwrap();

    ok(&a3(&[
        "experiment",
        "run",
        s,
        "--out",
        cut.to_str().unwrap(),
    ]));
    assert_eq!(
        std::fs::read(cut.join("tasks/1/result.json")).unwrap(),
        other
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(jd.join("result.json")).unwrap()).unwrap();
    assert_eq!(r["attempts"], 2, "{r}");
    let resumed = r["resumed_from_epoch"].as_u64().unwrap();
    assert!(resumed >= killed_at && resumed < 14, "{r}");
    assert!(r["core_seconds"].as_f64().unwrap() >= r["cpu_seconds"].as_f64().unwrap());

    for k in ["0", "1"] {
        let a = Checkpoint::load(&full.join("tasks").join(k).join("ckpt.safetensors")).unwrap();
        let b = Checkpoint::load(&cut.join("tasks").join(k).join("ckpt.safetensors")).unwrap();
        assert_eq!((a.epoch, b.epoch), (14, 14));
        assert_eq!(a.params.names, b.params.names);
        assert!(
            bits(&a) == bits(&b),
            "job {k}'s parameters differ from the uninterrupted run's"
        );
        assert!(a.adam == b.adam, "job {k}'s Adam state differs");
    }
    // The negative twin: the two seeds' checkpoints differ, so equal bits above mean something.
    let s3 = Checkpoint::load(&full.join("tasks/0/ckpt.safetensors")).unwrap();
    let s4 = Checkpoint::load(&full.join("tasks/1/ckpt.safetensors")).unwrap();
    assert!(bits(&s3) != bits(&s4));
    // The loss log holds each epoch once.
    assert_eq!(logged_epochs(&jd), 14);
}

/// Fake Slurm client commands in `bin/`: `sbatch` runs the array's tasks at once
/// (task 1 fails on the first submission: it is not run and accounted FAILED),
/// `squeue` shows an empty queue, `sacct` prints what `sbatch` accounted.
fn fake_slurm(dir: &Path) -> PathBuf {
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let sbatch = format!(
        r#"#!/bin/bash
state={state}
echo "$@" >> "$state/sbatch.args"
n=$(cat "$state/count" 2>/dev/null || echo 0); n=$((n+1)); echo $n > "$state/count"
id=$((100+n))
array=""; script=""
for a in "$@"; do case "$a" in --array=*) array="${{a#--array=}}";; --*) ;; *) script="$a";; esac; done
list="${{array%%\%*}}"
dir=$(dirname "$script")
for part in ${{list//,/ }}; do
  a=${{part%-*}}; b=${{part#*-}}
  for ((k=a; k<=b; k++)); do
    if [ $n = 1 ] && [ $k = 1 ]; then echo "${{id}}_$k|FAILED" >> "$state/acct"; continue; fi
    if SLURM_ARRAY_JOB_ID=$id SLURM_ARRAY_TASK_ID=$k bash "$script" > "$dir/tasks/$k/slurm-${{id}}_$k.out" 2>&1
    then echo "${{id}}_$k|COMPLETED" >> "$state/acct"; else echo "${{id}}_$k|FAILED" >> "$state/acct"; fi
  done
done
echo "$id;fake"
"#,
        state = dir.display()
    );
    let squeue = "#!/bin/bash\nexit 0\n".to_string();
    let sacct = format!(
        "#!/bin/bash\nfor a in \"$@\"; do id=$a; done\nwhile [ $# -gt 0 ]; do [ \"$1\" = -j ] && id=$2; shift; done\ngrep \"^${{id}}_\" {}/acct || true\n",
        dir.display()
    );
    for (name, text) in [("sbatch", sbatch), ("squeue", squeue), ("sacct", sacct)] {
        let p = bin.join(name);
        std::fs::write(&p, text).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    bin
}

fn path_with(bin: &Path) -> String {
    format!("{}:/usr/bin:/bin", bin.display())
}

#[test]
fn the_slurm_executor_writes_the_array_script_and_resubmits_a_failed_task() {
    let t = tempfile::tempdir().unwrap();
    let spec = write_spec(t.path(), TINY);
    let out = t.path().join("out");
    let bin = fake_slurm(t.path());
    let o = a3_env(
        &[
            "experiment",
            "run",
            spec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--executor",
            "slurm",
            "--jobs",
            "2",
            "--time",
            "0:30:00",
            "--mem",
            "1G",
            "--partition",
            "main",
            "--account",
            "lab",
            "--poll",
            "0.1",
            "--json",
        ],
        &[("PATH", &path_with(&bin))],
    );
    let text = ok(&o);
    let j: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(j["done"], 4, "{j}");
    assert_eq!(j["slurm_jobs"], serde_json::json!(["101", "102"]), "{j}");
    assert_eq!(j["resubmitted"], serde_json::json!([1]), "{j}");
    let args = std::fs::read_to_string(t.path().join("sbatch.args")).unwrap();
    let script = out.join("sweep.sbatch");
    assert_eq!(
        args,
        format!(
            "--parsable --array=0-3%2 {s}\n--parsable --array=1%2 {s}\n",
            s = script.display()
        )
    );
    let sb = std::fs::read_to_string(&script).unwrap();
    let d = out.display();
    let lines: Vec<&str> = sb
        .lines()
        .filter(|l| !l.starts_with("# ") && *l != "#")
        .collect();
    assert_eq!(
        lines,
        [
            "#!/bin/bash".to_string(),
            "#SBATCH --job-name=a3-tiny".into(),
            "#SBATCH --array=0-3%2".into(),
            "#SBATCH --cpus-per-task=1".into(),
            "#SBATCH --time=0:30:00".into(),
            "#SBATCH --mem=1G".into(),
            "#SBATCH --requeue".into(),
            "#SBATCH --open-mode=append".into(),
            format!("#SBATCH --output={d}/tasks/%a/slurm-%A_%a.out"),
            "#SBATCH --partition=main".into(),
            "#SBATCH --account=lab".into(),
            "set -eu".into(),
            format!("exec '{A3}' experiment job '{d}' --index \"$SLURM_ARRAY_TASK_ID\""),
        ]
    );
    let st = status_json(&out);
    assert_eq!(st["counts"]["done"], 4, "{st}");
    // The task's output went into its job folder.
    let task_out = std::fs::read_dir(out.join("tasks/1"))
        .unwrap()
        .filter_map(|e| e.ok())
        .any(|e| e.file_name().to_string_lossy() == "slurm-102_1.out");
    assert!(task_out);
    let log: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("slurm.json")).unwrap()).unwrap();
    assert_eq!(log["submissions"][1]["indices"], serde_json::json!([1]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("task 101_1: FAILED; resubmitting (1 of 3)"),
        "{err}"
    );
}

fn slurm_error(sbatch_body: &str, extra: &[&str]) -> (String, PathBuf, tempfile::TempDir) {
    let t = tempfile::tempdir().unwrap();
    let spec = write_spec(t.path(), TINY);
    let out = t.path().join("out");
    let bin = t.path().join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    if !sbatch_body.is_empty() {
        let p = bin.join("sbatch");
        std::fs::write(&p, format!("#!/bin/bash\n{sbatch_body}\n")).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let mut args = vec![
        "experiment",
        "run",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--executor",
        "slurm",
    ];
    args.extend_from_slice(extra);
    let t0 = Instant::now();
    // PATH is the fake folder alone: a real Slurm installed here must not answer.
    let o = a3_env(&args, &[("PATH", bin.to_str().unwrap())]);
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "took {:?}",
        t0.elapsed()
    );
    assert!(!o.status.success());
    (String::from_utf8_lossy(&o.stderr).into_owned(), out, t)
}

#[test]
fn slurm_failures_are_clear_errors_never_hangs() {
    // No sbatch at all: the script is written and the message says how to submit it.
    let (err, out, _t) = slurm_error("", &[]);
    assert!(
        err.contains("sbatch is not on PATH") && err.contains("--executor local"),
        "{err}"
    );
    assert!(
        err.contains(&format!("sbatch {}", out.join("sweep.sbatch").display())),
        "{err}"
    );
    assert!(out.join("sweep.sbatch").exists());
    // A controller that is down.
    let (err, _, _t) = slurm_error(
        "echo 'sbatch: error: Batch job submission failed: Unable to contact slurm controller (connect failure)' >&2; exit 1",
        &[],
    );
    assert!(
        err.contains("the Slurm controller does not answer") && err.contains("scontrol ping"),
        "{err}"
    );
    // A rejected submission.
    let (err, _, _t) = slurm_error(
        "echo 'sbatch: error: invalid partition specified: nope' >&2; exit 1",
        &["--partition", "nope"],
    );
    assert!(
        err.contains("sbatch refused the submission") && err.contains("invalid partition"),
        "{err}"
    );
    // A hanging sbatch is killed at the deadline.
    let (err, _, _t) = slurm_error("exec /bin/sleep 60", &["--slurm-timeout", "1"]);
    assert!(
        err.contains("did not finish within 1.0 s") && err.contains("controller up"),
        "{err}"
    );
    // A bad flag is refused before anything is written.
    let (err, out, _t) = slurm_error("exit 0", &["--time", "1 hour"]);
    assert!(err.contains("--time `1 hour`"), "{err}");
    assert!(!out.exists());
}

/// Runs only when `A3_SLURM=1` says a Slurm cluster is up here
/// (`sudo bash scripts/slurm-local.sh start`): the tiny sweep through real
/// `sbatch`, `squeue` and `sacct`.
#[test]
fn a_tiny_sweep_runs_through_a_real_slurm() {
    if std::env::var("A3_SLURM").as_deref() != Ok("1") {
        eprintln!("skipped: set A3_SLURM=1 with a Slurm cluster up (scripts/slurm-local.sh start)");
        return;
    }
    let t = tempfile::tempdir().unwrap();
    let spec = write_spec(t.path(), TINY);
    let out = t.path().join("out");
    let text = ok(&a3(&[
        "experiment",
        "run",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--executor",
        "slurm",
        "--jobs",
        "2",
        "--time",
        "0:10:00",
        "--mem",
        "500M",
        "--poll",
        "1",
        "--json",
    ]));
    let j: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(j["done"], 4, "{j}");
    assert_eq!(status_json(&out)["counts"]["done"], 4);
    ok(&a3(&["experiment", "report", out.to_str().unwrap()]));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("4 done"), "{md}");

    // A task SIGKILLed on the node mid-run: Slurm accounts it failed, the executor
    // resubmits it, it resumes from its checkpoint to the bits of a local run.
    let spec = write_spec(t.path(), LONGER);
    let local = t.path().join("local");
    let out = t.path().join("killed");
    let s = spec.to_str().unwrap();
    ok(&a3(&[
        "experiment",
        "run",
        s,
        "--out",
        local.to_str().unwrap(),
        "--jobs",
        "2",
    ]));
    let run = Command::new(A3)
        .args([
            "experiment",
            "run",
            s,
            "--out",
            out.to_str().unwrap(),
            "--executor",
            "slurm",
            "--jobs",
            "2",
            "--time",
            "0:10:00",
            "--mem",
            "500M",
            "--poll",
            "0.5",
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let jd = out.join("tasks/0");
    while !(logged_epochs(&jd) >= 3 && jd.join("ckpt.safetensors").exists()) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "task 0 logged no epochs in 120 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let attempt: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(jd.join("attempt.json")).unwrap()).unwrap();
    assert!(
        attempt["slurm_job"].as_str().unwrap().ends_with("_0"),
        "{attempt}"
    );
    let pid = attempt["pid"].to_string();
    assert!(Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .unwrap()
        .success());
    let o = run.wait_with_output().unwrap();
    let j: serde_json::Value = serde_json::from_str(ok(&o).trim()).unwrap();
    assert_eq!(j["done"], 2, "{j}");
    assert_eq!(j["resubmitted"], serde_json::json!([0]), "{j}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(jd.join("result.json")).unwrap()).unwrap();
    assert_eq!(r["attempts"], 2, "{r}");
    assert!(r["resumed_from_epoch"].as_u64().unwrap() >= 1, "{r}");
    for k in ["0", "1"] {
        let a = Checkpoint::load(&local.join("tasks").join(k).join("ckpt.safetensors")).unwrap();
        let b = Checkpoint::load(&out.join("tasks").join(k).join("ckpt.safetensors")).unwrap();
        assert!(
            bits(&a) == bits(&b) && a.adam == b.adam,
            "job {k} differs from the local run"
        );
    }
}
