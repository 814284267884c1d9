//! The text and JSON rendering of a model blob (`a3 inspect`): header, config, joint
//! bounds, the joint I/O table, the tensor and activation tables, CRC, and what the step
//! would need to run it — after validating it with the runtime's own parser, so a blob
//! this prints is one the controller accepts, and a bad one is refused with the parser's
//! reason.
use a3rnn_runtime::blob::{layout, Blob, Data};
use a3rnn_runtime::config::DIM_NAMES;
use a3rnn_runtime::units::{raw_to_joint, ARM_JOINTS};
use serde_json::{json, Value};
use std::fmt::Write as _;

/// Validate `bytes` (16-byte aligned) and render them as text or JSON.
pub fn render(bytes: &[u8], as_json: bool) -> anyhow::Result<String> {
    // BlobError is no_std (no std::error::Error); carry its sentence.
    let blob = Blob::parse(bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(if as_json {
        let mut s = serde_json::to_string_pretty(&to_json(&blob))?;
        s.push('\n');
        s
    } else {
        to_text(&blob)
    })
}

fn dims(shape: &a3rnn_runtime::params::Shape) -> Vec<u32> {
    shape.dims().to_vec()
}

fn data_bytes(d: &Data<'_>) -> usize {
    d.byte_len()
}

/// The raw unit of joint dimension `dim` (see `a3rnn_runtime::units`).
fn raw_unit(dim: usize) -> &'static str {
    if dim < ARM_JOINTS {
        "microrad"
    } else {
        "q15"
    }
}

fn joint_io_json(blob: &Blob<'_>) -> Vec<Value> {
    blob.joint_io()
        .iter()
        .enumerate()
        .map(|(dim, io)| {
            json!({
                "dim": dim,
                "raw_unit": raw_unit(dim),
                "in_offset": io.in_offset,
                "in_offset_real": raw_to_joint(dim, io.in_offset),
                "in_mult": io.in_rq.mult,
                "in_shift": io.in_rq.shift,
                "in_scale": io.in_rq.to_f64(),
                "out_offset": io.out_offset,
                "out_offset_real": raw_to_joint(dim, io.out_offset),
                "out_mult": io.out_rq.mult,
                "out_shift": io.out_rq.shift,
                "out_scale": io.out_rq.to_f64(),
            })
        })
        .collect()
}

/// The blob as a JSON value (stable keys, for scripts and reports).
pub fn to_json(blob: &Blob<'_>) -> Value {
    let tensors: Vec<Value> = blob
        .tensors()
        .enumerate()
        .map(|(i, t)| {
            json!({
                "entry": i,
                "id": t.param as u16,
                "name": t.param.name(),
                "kind": t.kind.name(),
                "dtype": t.data.dtype().name(),
                "shape": dims(&t.shape),
                "offset": t.offset,
                "bytes": data_bytes(&t.data),
                "scale": t.quant.scale,
                "zero_point": t.quant.zero_point,
                "requant_mult": t.quant.requant.mult,
                "requant_shift": t.quant.requant.shift,
            })
        })
        .collect();
    let acts: Vec<Value> = blob
        .acts()
        .map(|a| {
            json!({
                "id": a.act as u16,
                "name": a.act.name(),
                "dtype": a.dtype.name(),
                "scale": a.quant.scale,
                "zero_point": a.quant.zero_point,
                "requant_mult": a.quant.requant.mult,
                "requant_shift": a.quant.requant.shift,
            })
        })
        .collect();
    json!({
        "header": {
            "magic": String::from_utf8_lossy(&layout::MAGIC),
            "format_version": layout::VERSION,
            "total_len": blob.total_len(),
            "payload_offset": blob.payload_offset(),
            "tensor_count": blob.tensor_count(),
            "act_count": blob.act_count(),
            "crc32": format!("{:#010x}", blob.crc()),
        },
        "config": blob.config(),
        "bounds": blob.bounds(),
        "joint_io": joint_io_json(blob),
        "recipe": {
            "blind_ticks": blob.recipe().blind_ticks,
            "blind_frames": blob.recipe().blind_frames,
        },
        "step": step_json(blob),
        "tensors": tensors,
        "acts": acts,
    })
}

/// What the fixed-point step needs to run this blob: MACs per tick and RAM
/// (`State` + `Scratch`), or why it cannot plan it.
fn step_json(blob: &Blob<'_>) -> Value {
    use a3rnn_runtime::step::{Plan, SCRATCH_BYTES, STATE_BYTES};
    match Plan::new(blob) {
        Ok(plan) => json!({
            "plannable": true,
            "macs_per_tick": plan.macs(),
            "ram_bytes": STATE_BYTES + SCRATCH_BYTES,
            "state_bytes": STATE_BYTES,
            "scratch_bytes": SCRATCH_BYTES,
        }),
        Err(e) => json!({"plannable": false, "plan_error": e.to_string()}),
    }
}

fn step_text(blob: &Blob<'_>) -> String {
    let v = step_json(blob);
    if v["plannable"] == json!(true) {
        format!(
            "step: {} MAC per tick; RAM {} B (State {} + Scratch {})",
            v["macs_per_tick"], v["ram_bytes"], v["state_bytes"], v["scratch_bytes"]
        )
    } else {
        format!(
            "step: this runtime cannot plan the blob: {}",
            v["plan_error"]
        )
    }
}

/// The blob as human-readable text.
pub fn to_text(blob: &Blob<'_>) -> String {
    let mut s = String::new();
    let c = blob.config();
    let _ = writeln!(
        s,
        "model blob format v{} ({}), {} bytes, CRC-32 {:#010x} (verified)",
        layout::VERSION,
        String::from_utf8_lossy(&layout::MAGIC),
        blob.total_len(),
        blob.crc()
    );
    let _ = write!(s, "config: variant {}", c.variant.name());
    for (name, v) in DIM_NAMES.into_iter().zip(c.dims()) {
        let _ = write!(s, "  {name} {v}");
    }
    let _ = writeln!(s, "  tau_bu {}  tau_td {}", c.tau_bu, c.tau_td);
    let r = blob.recipe();
    let _ = writeln!(
        s,
        "recipe: blind ticks {}, first frame held {}",
        r.blind_ticks, r.blind_frames
    );
    let _ = writeln!(s, "{}", step_text(blob));
    let b = blob.bounds();
    let _ = writeln!(s, "joint bounds:");
    for j in 0..b.min.len() {
        let _ = writeln!(s, "  j{j}  min {:>10.5}  max {:>10.5}", b.min[j], b.max[j]);
    }
    let _ = writeln!(
        s,
        "joint I/O (raw: microrad for j0..j{}, Q15 gripper; model: Q14):",
        ARM_JOINTS - 1
    );
    let _ = writeln!(
        s,
        "  {:<3} {:<8} {:>11} {:>10} {:>15} {:>11} {:>10} {:>15}",
        "dim", "raw", "in_offset", "(real)", "in raw->Q14", "out_offset", "(real)", "out pred->raw"
    );
    for (dim, io) in blob.joint_io().iter().enumerate() {
        let _ = writeln!(
            s,
            "  j{:<2} {:<8} {:>11} {:>10.5} {:>15.6e} {:>11} {:>10.5} {:>15.6e}",
            dim,
            raw_unit(dim),
            io.in_offset,
            raw_to_joint(dim, io.in_offset),
            io.in_rq.to_f64(),
            io.out_offset,
            raw_to_joint(dim, io.out_offset),
            io.out_rq.to_f64()
        );
    }
    let _ = writeln!(
        s,
        "tensors: {} entries, payload at byte {}",
        blob.tensor_count(),
        blob.payload_offset()
    );
    let _ = writeln!(
        s,
        "  {:>3} {:<40} {:<13} {:<5} {:<16} {:>8} {:>8} {:>12} {:>6} {:>11} {:>5}",
        "id", "name", "kind", "dtype", "shape", "offset", "bytes", "scale", "zp", "mult", "shift"
    );
    let mut total = 0usize;
    for t in blob.tensors() {
        total += data_bytes(&t.data);
        let _ = writeln!(
            s,
            "  {:>3} {:<40} {:<13} {:<5} {:<16} {:>8} {:>8} {:>12.6e} {:>6} {:>11} {:>5}",
            t.param as u16,
            t.param.name(),
            t.kind.name(),
            t.data.dtype().name(),
            format!("{:?}", dims(&t.shape)),
            t.offset,
            data_bytes(&t.data),
            t.quant.scale,
            t.quant.zero_point,
            t.quant.requant.mult,
            t.quant.requant.shift
        );
    }
    let _ = writeln!(s, "  tensor data: {total} bytes");
    let _ = writeln!(s, "activations: {} entries", blob.act_count());
    for a in blob.acts() {
        let _ = writeln!(
            s,
            "  {:>3} {:<40} {:<5} scale {:.6e}  zp {}  mult {}  shift {}",
            a.act as u16,
            a.act.name(),
            a.dtype.name(),
            a.quant.scale,
            a.quant.zero_point,
            a.quant.requant.mult,
            a.quant.requant.shift
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use a3rnn_data::blob_writer::AlignedBlob;
    use a3rnn_data::blob_writer::{synthetic_spec, write_blob};
    use a3rnn_runtime::config::ModelConfig;

    fn blob_bytes() -> AlignedBlob {
        AlignedBlob::from_bytes(&write_blob(&synthetic_spec(ModelConfig::default(), 3)).unwrap())
    }

    #[test]
    fn inspect_blob_text_lists_header_config_and_every_tensor() {
        let a = blob_bytes();
        let text = render(a.bytes(), false).unwrap();
        let blob = a.parse().unwrap();
        assert!(text.contains(&format!("{} bytes", blob.total_len())));
        assert!(text.contains(&format!("{:#010x}", blob.crc())));
        assert!(text.contains("variant a3rnn"));
        for t in blob.tensors() {
            assert!(text.contains(t.param.name()), "{}", t.param.name());
        }
        assert!(text.contains("channel_shift") && text.contains("in.image"));
        assert!(text.contains("joint I/O"), "{text}");
        let io = blob.joint_io()[2];
        assert!(
            text.contains(&format!("{}", io.in_offset))
                && text.contains(&format!("{:.6e}", io.out_rq.to_f64())),
            "{text}"
        );
    }

    #[test]
    fn inspect_blob_json_round_trips_the_table() {
        let a = blob_bytes();
        let v: Value = serde_json::from_str(&render(a.bytes(), true).unwrap()).unwrap();
        let blob = a.parse().unwrap();
        assert_eq!(v["header"]["total_len"], blob.total_len());
        assert_eq!(v["config"]["d_td"], 32);
        let ts = v["tensors"].as_array().unwrap();
        assert_eq!(ts.len(), blob.tensor_count());
        for (j, t) in ts.iter().zip(blob.tensors()) {
            assert_eq!(j["name"], t.param.name());
            assert_eq!(j["offset"], t.offset);
            assert_eq!(j["bytes"], t.data.byte_len());
            assert_eq!(j["shape"], json!(t.shape.dims()));
        }
        let io = v["joint_io"].as_array().unwrap();
        assert_eq!(io.len(), blob.joint_io().len());
        for (j, (dim, e)) in io.iter().zip(blob.joint_io().iter().enumerate()) {
            assert_eq!(j["dim"], dim);
            assert_eq!(j["in_offset"], e.in_offset);
            assert_eq!(j["out_offset"], e.out_offset);
            assert_eq!(j["in_mult"], e.in_rq.mult);
            assert_eq!(j["out_shift"], e.out_rq.shift);
            // serde_json's default float parsing may be off by an ulp.
            let close = |v: &Value, want: f64| (v.as_f64().unwrap() - want).abs() <= 1e-12 * want;
            assert!(close(&j["in_scale"], e.in_rq.to_f64()), "{j}");
            assert!(close(&j["out_scale"], e.out_rq.to_f64()), "{j}");
        }
        assert_eq!(io[7]["raw_unit"], "q15");
        assert_eq!(io[0]["raw_unit"], "microrad");
    }

    #[test]
    fn inspect_refuses_a_corrupt_blob_with_the_reason_in_words() {
        let mut bytes = blob_bytes().bytes().to_vec();
        bytes[300] ^= 4;
        let e = render(AlignedBlob::from_bytes(&bytes).bytes(), false).unwrap_err();
        assert!(e.to_string().contains("CRC mismatch"), "{e}");
        let e = render(AlignedBlob::from_bytes(b"hello, world").bytes(), true).unwrap_err();
        assert!(e.to_string().contains("not a model blob"), "{e}");
    }
}
