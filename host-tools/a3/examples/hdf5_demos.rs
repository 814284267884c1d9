//! robosuite's `demo.hdf5` of an `a3 collect` recording's commands, made by robosuite's own
//! `DataCollectionWrapper` and `gather_demonstrations_as_hdf5` (the way a teleoperated set is
//! recorded), for trying `a3 import` on a full training set:
//!
//! ```sh
//! a3 collect --out runs/demos.mcap
//! cargo run --release -p a3 --example hdf5_demos -- runs/demos.mcap runs/hdf5
//! a3 import robosuite runs/hdf5/demo.hdf5 --out runs/demos-imported.mcap
//! ```
#[path = "../tests/support/make_hdf5.rs"]
mod make_hdf5;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        args.len() == 3,
        "usage: hdf5_demos DEMOS.mcap OUT_DIR (writes OUT_DIR/demo.hdf5)"
    );
    let rec = a3rnn_data::dataset::read_recording(&std::fs::read(&args[1])?)?;
    std::fs::create_dir_all(&args[2])?;
    make_hdf5::make_hdf5(&rec.episodes, std::path::Path::new(&args[2]), true);
    println!("{}/demo.hdf5: {} episodes", args[2], rec.episodes.len());
    Ok(())
}
