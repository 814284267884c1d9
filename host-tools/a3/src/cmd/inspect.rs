//! `a3 inspect BLOB [--json]`: what a model blob holds — header, config,
//! joint bounds, the joint I/O table, the tensor and activation tables, CRC — after validating it
//! with the runtime's own parser, so a blob this prints is one the controller
//! accepts, and a bad one is refused with the parser's reason.
//!
//! The rendering is [`a3rnn_quantize::inspect`]; this is its arguments.
use a3rnn_data::blob_writer::AlignedBlob;
pub use a3rnn_quantize::inspect::{render, to_json, to_text};
use anyhow::Context;
use std::path::PathBuf;

/// Arguments of `a3 inspect`.
#[derive(clap::Args, Debug)]
#[command(after_help = "Example:\n  a3 inspect models/default/model.a3b")]
pub struct InspectArgs {
    /// The model blob file.
    pub blob: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Run `a3 inspect`.
pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let buf = AlignedBlob::read(&args.blob)
        .with_context(|| format!("reading {}", args.blob.display()))?;
    let out = render(buf.bytes(), args.json)
        .with_context(|| format!("{} is not a usable model blob", args.blob.display()))?;
    print!("{out}");
    Ok(())
}
