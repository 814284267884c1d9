//! Real robosuite (and robomimic-layout) HDF5 files of collected episodes' commands, made by
//! `host-tools/plant/tests/make_hdf5.py` in the simulator's venv. Shared by
//! `tests/import_cli.rs` and `examples/hdf5_demos.rs` (both include this file by path).
use a3rnn_data::dataset::Episode;
use a3rnn_loop::plant::venv;
use std::path::Path;
use std::process::Command;

/// Write `dir/commands.json` (each episode's seed, cube place and per-tick commands) and run
/// the helper on it: `dir/demo.hdf5`, and unless `robosuite_only` the robomimic and defective
/// files. Panics with the helper's output when it fails.
pub fn make_hdf5(collected: &[Episode], dir: &Path, robosuite_only: bool) {
    // Each tick's command as f64 of the f32 the plant was sent: JSON then carries the exact
    // value to Python, so robosuite gets the same actions the plant got.
    let episodes: Vec<_> = collected
        .iter()
        .map(|e| {
            serde_json::json!({
                "seed": e.seed,
                "cube_xy": e.cube_xy.map(f64::from),
                "commands": e.targets.iter().map(|t| t.map(f64::from)).collect::<Vec<_>>(),
            })
        })
        .collect();
    let cmds = dir.join("commands.json");
    std::fs::write(
        &cmds,
        serde_json::json!({ "episodes": episodes }).to_string(),
    )
    .unwrap();
    let v = venv::venv_dir();
    venv::ensure_venv(&v).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../plant/tests/make_hdf5.py");
    let mut cmd = Command::new(venv::venv_python(&v));
    cmd.arg(script)
        .arg(&cmds)
        .arg(dir)
        .env(
            "MUJOCO_GL",
            std::env::var("MUJOCO_GL").unwrap_or_else(|_| "egl".into()),
        )
        .env(
            "NPY_DISABLE_CPU_FEATURES",
            a3rnn_loop::plant::bridge::NUMPY_NO_AVX512,
        );
    if robosuite_only {
        cmd.arg("--robosuite-only");
    }
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "make_hdf5.py failed:\n{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}
