//! The bounds of every count, size and duration flag of `a3`, in one table, checked
//! when the arguments are parsed (clap `value_parser`s), so a mistyped number is
//! refused at once with the flag and its bound named, never after minutes of work or
//! by a capacity overflow.
//!
//! | flag | bound | why |
//! |---|---|---|
//! | `--episodes`, `--held-out-episodes`, `--calib-episodes` | ≤ 10 000 | ~28 h of closed loop at 0.1 s × 120 ticks; plans are held in memory |
//! | `--ticks`, `--blind-ticks`, `--snapshot-frames` entries | ≤ 10 000 | 1000 s of 0.1 s ticks; the demonstrations have 120 |
//! | `--repeat` | 1..=1000 | control steps per tick (the plant runs at 20 Hz) |
//! | `--epochs`, `--ckpt-every`, `--joint-only-epochs`, `--tau-td-warm-epochs`, `--snapshot-epochs` entries | ≤ 100 000 | a 300-epoch run takes ~20 min |
//! | `--batch` | 1..=1000 | sequences per step |
//! | `--threads` | 1..=4 × this machine's cores | more threads than that only slows the run down |
//! | `--snapshot-epochs`, `--snapshot-frames` | ≤ 1000 entries | pictures per run |
//! | `--image-size` | ≤ 64 MiB | the header's lengths are u32; a controller's flash is 1–8 MiB |
//! | `--deadline-ms` | finite, in (0, 60 000] | a tick budget in milliseconds |
//! | `--deadline-insns` | 1..=10¹² | guest instructions per tick |
//! | `--jobs` (experiment) | 1..=1000 | jobs at once; a sweep has at most 1000 |
//! | `--max-resubmits` | ≤ 100 | resubmissions of one Slurm task |
//! | `--poll`, `--slurm-timeout` | finite, in [0.05, 3600] s | a look at the Slurm queue; one Slurm command |
//! | `--places`, `--grid` (eval, verify) | ≤ 10 000 places, each within ±0.3 m of the table's centre | the plant's table (`plant::MAX_PLACE_M`) |
//! | `--seed` (eval, verify) | seed + episodes ≤ 2⁶⁴ − 1 | episode k resets with seed + k (checked by the loop's plan) |
use std::fmt::Display;
use std::str::FromStr;

/// Most episodes in one set (trained, held-out, calibration).
pub const MAX_EPISODES: usize = 10_000;
/// Most ticks per episode.
pub const MAX_TICKS: usize = 10_000;
/// Most control steps held per tick.
pub const MAX_REPEAT: u16 = 1000;
/// Most epochs (and any epoch a flag names).
pub const MAX_EPOCHS: u64 = 100_000;
/// Most sequences per batch.
pub const MAX_BATCH: usize = 1000;
/// Most entries in a list flag.
pub const MAX_LIST: usize = 1000;
/// Largest flash image, bytes.
pub const MAX_IMAGE_SIZE: usize = 64 << 20;
/// Largest tick deadline, milliseconds.
pub const MAX_DEADLINE_MS: f64 = 60_000.0;
/// Largest tick budget, guest instructions.
pub const MAX_DEADLINE_INSNS: u64 = 1_000_000_000_000;

/// Most worker threads: 4 × this machine's cores.
pub fn max_threads() -> usize {
    4 * std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn in_range<T: FromStr + PartialOrd + Display + Copy>(s: &str, lo: T, hi: T) -> Result<T, String>
where
    T::Err: Display,
{
    let v: T = s.trim().parse().map_err(|e| format!("{e}"))?;
    if v < lo || v > hi {
        return Err(format!("{v} is out of range: it must be in {lo}..={hi}"));
    }
    Ok(v)
}

/// `--episodes` and the like: 0..=[`MAX_EPISODES`].
pub fn episodes(s: &str) -> Result<usize, String> {
    in_range(s, 0, MAX_EPISODES)
}
/// `--ticks`: 1..=[`MAX_TICKS`].
pub fn ticks(s: &str) -> Result<usize, String> {
    in_range(s, 1, MAX_TICKS)
}
/// A tick index or count that may be 0 (`--blind-ticks`, a snapshot frame): 0..=[`MAX_TICKS`].
pub fn tick_index(s: &str) -> Result<usize, String> {
    in_range(s, 0, MAX_TICKS)
}
/// `--repeat`: 1..=[`MAX_REPEAT`].
pub fn repeat(s: &str) -> Result<u16, String> {
    in_range(s, 1, MAX_REPEAT)
}
/// `--epochs`, and any epoch count or index: 0..=[`MAX_EPOCHS`].
pub fn epochs(s: &str) -> Result<u64, String> {
    in_range(s, 0, MAX_EPOCHS)
}
/// `--batch`: 1..=[`MAX_BATCH`].
pub fn batch(s: &str) -> Result<usize, String> {
    in_range(s, 1, MAX_BATCH)
}
/// `--threads`: 1..=[`max_threads`].
pub fn threads(s: &str) -> Result<usize, String> {
    in_range(s, 1, max_threads())
        .map_err(|e| format!("{e} (4 × this machine's cores; more only slows the run down)"))
}
/// `--image-size`: 1..=[`MAX_IMAGE_SIZE`].
pub fn image_size(s: &str) -> Result<usize, String> {
    in_range(s, 1, MAX_IMAGE_SIZE)
}
/// `--deadline-ms`: a finite number in (0, [`MAX_DEADLINE_MS`]].
pub fn deadline_ms(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if !(v.is_finite() && v > 0.0 && v <= MAX_DEADLINE_MS) {
        return Err(format!(
            "{v}: a deadline must be a finite number of milliseconds in (0, {MAX_DEADLINE_MS}]"
        ));
    }
    Ok(v)
}
/// `--deadline-insns`: 1..=[`MAX_DEADLINE_INSNS`].
pub fn deadline_insns(s: &str) -> Result<u64, String> {
    in_range(s, 1, MAX_DEADLINE_INSNS)
}

/// `--jobs` of `a3 experiment run`: 1..=1000 (a sweep's most jobs).
pub fn jobs(s: &str) -> Result<usize, String> {
    in_range(s, 1, 1000)
}
/// `--max-resubmits`: 0..=100.
pub fn resubmits(s: &str) -> Result<u32, String> {
    in_range(s, 0, 100)
}
/// `--poll`, `--slurm-timeout`: a finite number of seconds in [0.05, 3600].
pub fn poll_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if !(v.is_finite() && (0.05..=3600.0).contains(&v)) {
        return Err(format!(
            "{v}: seconds between looks at the queue, in [0.05, 3600]"
        ));
    }
    Ok(v)
}

/// `--places "x,y;x,y;…"`: finite places on the table, at most [`MAX_EPISODES`].
pub fn places(s: &str) -> Result<crate::cmd::eval::Places, String> {
    a3rnn_loop::places::parse_places(s, MAX_EPISODES).map(crate::cmd::eval::Places)
}

/// `--grid "X0:X1:NX,Y0:Y1:NY"`: NX × NY places (both ends included), on the table.
pub fn grid(s: &str) -> Result<crate::cmd::eval::Places, String> {
    a3rnn_loop::places::parse_grid(s, MAX_EPISODES).map(crate::cmd::eval::Places)
}

/// A list flag: at most [`MAX_LIST`] entries.
pub fn list_len<T>(flag: &str, v: &[T]) -> anyhow::Result<()> {
    anyhow::ensure!(
        v.len() <= MAX_LIST,
        "{flag} has {} entries: at most {MAX_LIST}",
        v.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_bound_admits_its_edge_and_refuses_past_it() {
        assert_eq!(episodes("10000"), Ok(10_000));
        assert!(episodes("10001").unwrap_err().contains("0..=10000"));
        assert!(episodes("18446744073709551615").is_err());
        assert!(episodes("-1").is_err());
        assert_eq!(ticks("1"), Ok(1));
        assert!(ticks("0").is_err());
        assert!(repeat("1001").is_err());
        assert!(epochs("100001").is_err());
        assert!(batch("0").is_err());
        assert_eq!(threads("1"), Ok(1));
        assert!(threads("100000").unwrap_err().contains("cores"));
        assert!(image_size("4294967296").unwrap_err().contains("67108864"));
        assert!(deadline_insns("0").is_err());
        for bad in ["NaN", "inf", "-inf", "0", "-5", "60000.5"] {
            assert!(deadline_ms(bad).is_err(), "{bad}");
        }
        assert_eq!(deadline_ms("100"), Ok(100.0));
        assert!(list_len("--snapshot-epochs", &vec![0u64; 1001]).is_err());
        assert!(list_len("--snapshot-epochs", &vec![0u64; 1000]).is_ok());
    }

    #[test]
    fn places_and_grids_parse_and_refuse_what_the_table_cannot_hold() {
        assert_eq!(
            places("0,-0.1; 0.02,0.05").unwrap().0,
            vec![[0.0, -0.1], [0.02, 0.05]]
        );
        for bad in ["", "0.1", "0,0,0", "0.5,0", "0,nan", "x,0", "0,-inf"] {
            assert!(places(bad).is_err(), "{bad}");
        }
        assert!(places("0.31,0").unwrap_err().contains("±0.3 m"));
        let g = grid("-0.1:0.1:3,0:0.2:2").unwrap().0;
        assert_eq!(g.len(), 6);
        assert_eq!(g[0], [-0.1, 0.0]);
        assert_eq!(g[5], [0.1, 0.2]);
        assert_eq!(grid("0:0:1,0.1:0.1:1").unwrap().0, vec![[0.0, 0.1]]);
        for bad in [
            "0:1:2",
            "0:0.1:0,0:0:1",
            "0:0.1:1,0:0:1",
            "-0.4:0:2,0:0:1",
            "0:0.1:101,0:0.1:100",
        ] {
            assert!(grid(bad).is_err(), "{bad}");
        }
    }
}
