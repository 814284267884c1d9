//! `losses.csv`: one row per epoch with every loss term, every attention
//! metric and the epoch's wall time.
//!
//! The columns come from one table ([`COLUMNS`]), so the writer, the reader and
//! the plot cannot disagree about them.
use super::api::{AttnMetrics, LossTerms};
use anyhow::{bail, ensure, Context, Result};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// One epoch's numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpochRow {
    /// 1-based epoch number.
    pub epoch: u64,
    /// Mean loss terms over the epoch's batches.
    pub loss: LossTerms,
    /// Mean attention metrics over the epoch's batches.
    pub attn: AttnMetrics,
    /// Wall time of the epoch, seconds.
    pub seconds: f64,
}

/// A value column: its CSV name and how to read it from a row.
pub type Column = (&'static str, fn(&EpochRow) -> f64);

/// Every value column after `epoch`, in file order: the loss terms, then the
/// attention metrics, then `seconds`.
pub const COLUMNS: &[Column] = &[
    ("body", |r| r.loss.body as f64),
    ("rec_per", |r| r.loss.rec_per as f64),
    ("rec_fov_enc", |r| r.loss.rec_fov_enc as f64),
    ("rec_fov_dec", |r| r.loss.rec_fov_dec as f64),
    ("reg_coord", |r| r.loss.reg_coord as f64),
    ("reg_fov", |r| r.loss.reg_fov as f64),
    ("reg_move", |r| r.loss.reg_move as f64),
    ("reg_bounds", |r| r.loss.reg_bounds as f64),
    ("total", |r| r.loss.total as f64),
    ("td_px_dist", |r| r.attn.td_px_dist as f64),
    ("td_within_3px", |r| r.attn.td_within_3px as f64),
    ("td_entropy", |r| r.attn.td_entropy as f64),
    ("bu_px_dist", |r| r.attn.bu_px_dist as f64),
    ("seconds", |r| r.seconds),
];

/// The header line (without newline).
pub fn header() -> String {
    let mut h = String::from("epoch");
    for (name, _) in COLUMNS {
        h.push(',');
        h.push_str(name);
    }
    h
}

fn format_row(r: &EpochRow) -> String {
    let mut s = r.epoch.to_string();
    for (_, get) in COLUMNS {
        // `{}` of f64 is the shortest representation that reads back exactly.
        let _ = write!(s, ",{}", get(r));
    }
    s
}

fn set(row: &mut EpochRow, name: &str, v: f64) {
    let f = v as f32;
    match name {
        "body" => row.loss.body = f,
        "rec_per" => row.loss.rec_per = f,
        "rec_fov_enc" => row.loss.rec_fov_enc = f,
        "rec_fov_dec" => row.loss.rec_fov_dec = f,
        "reg_coord" => row.loss.reg_coord = f,
        "reg_fov" => row.loss.reg_fov = f,
        "reg_move" => row.loss.reg_move = f,
        "reg_bounds" => row.loss.reg_bounds = f,
        "total" => row.loss.total = f,
        "td_px_dist" => row.attn.td_px_dist = f,
        "td_within_3px" => row.attn.td_within_3px = f,
        "td_entropy" => row.attn.td_entropy = f,
        "bu_px_dist" => row.attn.bu_px_dist = f,
        "seconds" => row.seconds = v,
        _ => {}
    }
}

/// Read a `losses.csv` written by [`LossLog`].
pub fn read_csv(path: &Path) -> Result<Vec<EpochRow>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let head = lines.next().unwrap_or_default();
    if head != header() {
        bail!(
            "{}: header `{head}` is not this build's `{}`",
            path.display(),
            header()
        );
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate().filter(|(_, l)| !l.is_empty()) {
        let fields: Vec<&str> = line.split(',').collect();
        ensure!(
            fields.len() == COLUMNS.len() + 1,
            "{} line {}: {} fields, expected {}",
            path.display(),
            i + 2,
            fields.len(),
            COLUMNS.len() + 1
        );
        let mut row = EpochRow {
            epoch: fields[0]
                .parse()
                .with_context(|| format!("{} line {}: epoch", path.display(), i + 2))?,
            ..Default::default()
        };
        for ((name, _), f) in COLUMNS.iter().zip(&fields[1..]) {
            let v: f64 = f
                .parse()
                .with_context(|| format!("{} line {}: `{name}`", path.display(), i + 2))?;
            set(&mut row, name, v);
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The epoch log. Every [`LossLog::append`] rewrites the whole file through
/// [`a3rnn_data::fsutil::atomic_write`], so a killed run keeps every epoch it logged and
/// the file is never torn (a few thousand rows take well under a millisecond).
pub struct LossLog {
    path: PathBuf,
    rows: Vec<EpochRow>,
}

impl LossLog {
    /// Start a fresh log (replaces an existing file with the header alone).
    pub fn create(path: &Path) -> Result<LossLog> {
        let log = LossLog {
            path: path.to_path_buf(),
            rows: Vec::new(),
        };
        log.write()?;
        Ok(log)
    }

    /// Continue a log after `--resume` from epoch `done`: rows past `done` (from
    /// the interrupted run, after its last checkpoint) are dropped so every
    /// epoch appears once. A missing log starts fresh.
    pub fn resume(path: &Path, done: u64) -> Result<LossLog> {
        let rows: Vec<EpochRow> = if path.exists() {
            read_csv(path)?
                .into_iter()
                .filter(|r| r.epoch <= done)
                .collect()
        } else {
            Vec::new()
        };
        let log = LossLog {
            path: path.to_path_buf(),
            rows,
        };
        log.write()?;
        Ok(log)
    }

    fn write(&self) -> Result<()> {
        let mut text = header();
        text.push('\n');
        for r in &self.rows {
            text.push_str(&format_row(r));
            text.push('\n');
        }
        a3rnn_data::fsutil::atomic_write(&self.path, |f| Ok(f.write_all(text.as_bytes())?))
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Add one epoch's row and rewrite the file.
    pub fn append(&mut self, row: &EpochRow) -> Result<()> {
        self.rows.push(*row);
        self.write()
    }

    /// Where the log is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The rows logged so far.
    pub fn rows(&self) -> &[EpochRow] {
        &self.rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(epoch: u64, x: f32) -> EpochRow {
        EpochRow {
            epoch,
            loss: LossTerms {
                body: x,
                rec_per: 2.0 * x,
                rec_fov_enc: 3.0 * x,
                rec_fov_dec: 4.0 * x,
                reg_coord: 5.0 * x,
                reg_fov: 6.0 * x,
                reg_move: 7.0 * x,
                reg_bounds: 8.0 * x,
                total: 9.0 * x,
            },
            attn: AttnMetrics {
                td_px_dist: 10.0 * x,
                td_within_3px: 0.5,
                td_entropy: 6.93,
                bu_px_dist: 1.25,
            },
            seconds: 0.125,
        }
    }

    #[test]
    fn header_names_every_field() {
        assert_eq!(
            header(),
            "epoch,body,rec_per,rec_fov_enc,rec_fov_dec,reg_coord,reg_fov,reg_move,\
             reg_bounds,total,td_px_dist,td_within_3px,td_entropy,bu_px_dist,seconds"
        );
    }

    #[test]
    fn rows_read_back_exactly_one_per_epoch() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("losses.csv");
        let mut log = LossLog::create(&path).unwrap();
        let rows: Vec<EpochRow> = (1..=3).map(|e| row(e, 0.1 / e as f32)).collect();
        for r in &rows {
            log.append(r).unwrap();
        }
        assert_eq!(read_csv(&path).unwrap(), rows);
    }

    #[test]
    fn resume_drops_rows_after_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("losses.csv");
        let mut log = LossLog::create(&path).unwrap();
        for e in 1..=5 {
            log.append(&row(e, e as f32)).unwrap();
        }
        drop(log);
        let mut log = LossLog::resume(&path, 3).unwrap();
        log.append(&row(4, 40.0)).unwrap();
        let back = read_csv(&path).unwrap();
        assert_eq!(
            back.iter().map(|r| r.epoch).collect::<Vec<_>>(),
            [1, 2, 3, 4]
        );
        assert_eq!(back[3].loss.body, 40.0);
    }
}
