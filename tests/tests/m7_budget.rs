//! The Cortex-M7 budget (`budget/m7.toml`): the default model's per-tick
//! guest instructions under QEMU (`-icount shift=0`), its RAM (statics +
//! stack high water by painting) and flash (ELF code + rodata, the blob).
//! Run by `scripts/budget.sh` (in `scripts/test.sh`): fails when any figure
//! grows by more than 2 %; `scripts/budget.sh --update` rewrites the file.
//! The model: the committed default model, `models/default/model.a3b` (the
//! controller `scripts/run.sh` flashes).
use a3rnn_tests as common;

use a3rnn_data::blob_writer::AlignedBlob;
use a3rnn_loop::link::qemu_command;
use a3rnn_runtime::blob::Blob;
use a3rnn_runtime::step::Plan;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// Allowed growth of any figure before the check fails.
const GROWTH: f64 = 0.02;
/// Figures in the file, in order, with what they are.
const FIGURES: &[(&str, &str)] = &[
    (
        "feed_worst_insns",
        "guest instructions of the whole Firmware::feed (frame in -> reply out), the worst over the corpus of frame kinds and ticks",
    ),
    (
        "feed_typical_insns",
        "guest instructions of the whole Firmware::feed of a noise frame (the 2nd tick)",
    ),
    (
        "tick_insns",
        "guest instructions of the policy call alone (tick_cost) of a noise frame (the 2nd tick)",
    ),
    (
        "ram_peak",
        "RAM peak in bench mode: statics + the deepest stack since reset (boot and every feed; the Firmware value and link buffers included)",
    ),
    (
        "ram_peak_link",
        "RAM peak in link mode: statics + the stack high water since reset after serving frames over the link",
    ),
    (
        "ram_statics",
        "RAM statics: .data + .bss + .uninit (State, Scratch, link buffers)",
    ),
    (
        "ram_stack",
        "stack high water below the caller during Firmware::feed (painting)",
    ),
    (
        "ram_firmware",
        "the Firmware value (link buffers) in the caller's frame",
    ),
    (
        "flash_code",
        "ELF .vector_table + .text + .rodata + .data (loaded from flash)",
    ),
    ("flash_blob", "the model blob in the flash partition"),
];

/// Sizes of the named sections of a 32-bit little-endian ELF.
fn elf_sections(elf: &[u8]) -> BTreeMap<String, u64> {
    let u16_at = |o: usize| u16::from_le_bytes(elf[o..o + 2].try_into().unwrap()) as usize;
    let u32_at = |o: usize| u32::from_le_bytes(elf[o..o + 4].try_into().unwrap()) as usize;
    assert_eq!(&elf[..5], b"\x7fELF\x01", "a 32-bit ELF");
    let (shoff, shentsize, shnum, shstrndx) =
        (u32_at(0x20), u16_at(0x2E), u16_at(0x30), u16_at(0x32));
    let sh = |i: usize| shoff + i * shentsize;
    let strtab = u32_at(sh(shstrndx) + 0x10);
    let mut out = BTreeMap::new();
    for i in 0..shnum {
        let name_off = strtab + u32_at(sh(i));
        let end = elf[name_off..].iter().position(|&b| b == 0).unwrap();
        let name = String::from_utf8_lossy(&elf[name_off..name_off + end]).into_owned();
        out.insert(name, u32_at(sh(i) + 0x14) as u64);
    }
    out
}

/// `key value…` lines of the bench output.
fn lines(text: &str) -> Vec<Vec<&str>> {
    text.lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|w| !w.is_empty())
        .collect()
}

fn value(ls: &[Vec<&str>], key: &str, nth: usize) -> u64 {
    ls.iter()
        .find(|w| w[0] == key)
        .and_then(|w| w.get(nth))
        .unwrap_or_else(|| panic!("the bench printed no {key}"))
        .parse()
        .unwrap()
}

/// `key = integer` lines of the budget file.
fn read_budget(text: &str) -> BTreeMap<String, u64> {
    text.lines()
        .filter_map(|l| {
            let l = l.split('#').next()?.trim();
            let (k, v) = l.split_once('=')?;
            Some((
                k.trim().to_string(),
                v.trim().replace('_', "").parse().ok()?,
            ))
        })
        .collect()
}

/// The CMSIS-NN comparison of issue 13 (exact guest instructions per call
/// under this QEMU, `arm_convolve_s8` etc., gcc 12 -O3): insns per MAC.
const CMSIS_NN: &[(&str, &str, u64, f64)] = &[
    (
        "cnn.trunk1",
        "conv 64x64x3 -> 32x32x16 3x3 s2",
        442_368,
        4.86,
    ),
    ("cnn.trunk2", "conv 32x32x16 -> 32x32x32", 4_718_592, 2.14),
    (
        "cnn.bu_head",
        "conv 32x32x32 -> 32x32x16 (BU head)",
        4_718_592,
        2.07,
    ),
    (
        "cnn.td_head",
        "conv 32x32x32 -> 32x32x32 (TD head)",
        9_437_184,
        1.93,
    ),
];

/// Serve a few frames (noise, then black) over the link under QEMU, as `a3 verify
/// --target qemu-m7` does; the firmware's stack high water since reset in link mode
/// (it prints it on stderr at end of input).
fn link_stack(elf: &std::path::Path, blob: &[u8]) -> u64 {
    use a3rnn_loop::link::{FirmwareLink, LinkOptions, Target};
    let dir = common::temp_dir("m7-budget-link");
    let path = dir.join("flash.bin");
    std::fs::write(&path, common::flash_image(blob)).unwrap();
    let opts = LinkOptions {
        program: Some(elf.to_path_buf()),
        target: Target::QemuM7,
        ..LinkOptions::default()
    };
    let mut link = FirmwareLink::spawn(&path, &opts).unwrap();
    link.hello().unwrap();
    let joints = [0, -785_398, 0, -2_356_194, 0, 1_570_796, 785_398, 0];
    let mut x = 0x1234_5678u32;
    let noise: Vec<u8> = (0..a3rnn_firmware_sim::link::IMAGE_BYTES)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x >> 24) as u8
        })
        .collect();
    let black = vec![0u8; noise.len()];
    for (t, img) in [&noise, &noise, &black, &black].iter().enumerate() {
        link.observe(t as u32 + 1, img, &joints).unwrap();
    }
    let (st, stderr) = link.close_with_stderr().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        st.success(),
        "the link-mode firmware exited {st:?}: {stderr}"
    );
    let words: Vec<&str> = stderr.split_whitespace().collect();
    let at = words
        .windows(3)
        .position(|w| w[0] == "high" && w[1] == "water")
        .unwrap_or_else(|| panic!("no stack high water on stderr: {stderr}"));
    words[at + 2].parse().unwrap()
}

/// Run `firmware-m7 --bench 2` under QEMU on a flash image of `blob`; its stdout.
fn bench(elf: &std::path::Path, blob: &[u8], what: &str) -> String {
    let dir = common::temp_dir("m7-budget");
    let path = dir.join("flash.bin");
    std::fs::write(&path, common::flash_image(blob)).unwrap();
    let out = qemu_command(elf, &path, &["--bench".into(), "2".into()])
        .output()
        .expect("qemu-system-arm runs (scripts/setup.sh installs it)");
    let _ = std::fs::remove_dir_all(&dir);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "firmware-m7 --bench on {what} failed ({:?}):\n{text}{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        value(&lines(&text), "status", 1) & 1,
        0,
        "{what} did not run (safe mode)"
    );
    text
}

#[test]
#[ignore = "run by scripts/budget.sh (scripts/test.sh): boots QEMU on the default model"]
fn m7_budget() {
    let committed = AlignedBlob::read(&common::repo().join("models/default/model.a3b")).unwrap();
    let blob = committed.bytes();
    let macs = Plan::new(&Blob::parse(blob).unwrap()).unwrap().macs() as u64;
    // `scripts/budget.sh --canary` builds the firmware with its features (the
    // budget's own check: it must fail then).
    let features = std::env::var("A3_BUDGET_FEATURES").unwrap_or_default();
    let features: Vec<&str> = features.split(',').filter(|f| !f.is_empty()).collect();
    let elf = common::m7_elf_with(&features);
    let t0 = std::time::Instant::now();
    let text = bench(&elf, blob, "the committed model");
    // A model that stresses the data-dependent paths differently: an untrained blob of
    // the same config (`budget/untrained-s0.a3b`: `a3 train --epochs 0 --seed 0`, then
    // `a3 quantize` on runs/demos.mcap). The worst case is over both models.
    let stress = AlignedBlob::read(&common::repo().join("budget/untrained-s0.a3b")).unwrap();
    let stress_text = bench(&elf, stress.bytes(), "the untrained model");
    let stack_link = link_stack(&elf, blob);
    let ls = lines(&text);
    let stress_ls = lines(&stress_text);
    let secs = t0.elapsed().as_secs_f64();

    // The meter: a loop of known length, measured (40-instruction resolution).
    let (want, got) = (value(&ls, "calibration", 1), value(&ls, "calibration", 2));
    assert!(
        got.abs_diff(want) <= 200,
        "the instruction meter is off: a {want}-instruction loop measured {got}"
    );
    assert_eq!(
        value(&ls, "status", 1) & 1,
        0,
        "the model did not run (safe mode)"
    );
    let ticks: Vec<u64> = ls
        .iter()
        .filter(|w| w[0] == "tick")
        .map(|w| w[2].parse().unwrap())
        .collect();
    let tick = *ticks.last().unwrap();
    // `frame KIND T TICK FEED`: per (model, kind), the worst whole feed over its ticks.
    let mut kinds: Vec<(String, u64, u64)> = Vec::new();
    for (model, ls) in [("committed", &ls), ("untrained", &stress_ls)] {
        for w in ls.iter().filter(|w| w[0] == "frame") {
            let (kind, feed): (String, u64) = (format!("{model} {}", w[1]), w[4].parse().unwrap());
            match kinds.iter_mut().find(|k| k.0 == kind) {
                Some(k) => {
                    k.1 = k.1.max(feed);
                    k.2 = k.2.min(feed);
                }
                None => kinds.push((kind, feed, feed)),
            }
        }
        // The seeded search's worst frame (fresh boot, first tick).
        let w = value(ls, "search_worst", 1);
        kinds.push((format!("{model} searched"), w, w));
    }
    assert!(
        kinds.iter().any(|k| k.0 == "committed black")
            && kinds.iter().any(|k| k.0 == "untrained black"),
        "the corpus holds the black and the noise frames: {kinds:?}"
    );
    let worst = kinds.iter().max_by_key(|k| k.1).unwrap().clone();
    let typical = ls
        .iter()
        .filter(|w| w[0] == "frame" && w[1] == "noise")
        .map(|w| w[4].parse::<u64>().unwrap())
        .next_back()
        .unwrap();
    let elf_bytes = std::fs::read(&elf).unwrap();
    let sec = elf_sections(&elf_bytes);
    let flash_code: u64 = [".vector_table", ".text", ".rodata", ".data"]
        .iter()
        .map(|s| sec.get(*s).copied().unwrap_or(0))
        .sum();
    let measured: BTreeMap<&str, u64> = [
        ("feed_worst_insns", worst.1),
        ("feed_typical_insns", typical),
        ("tick_insns", tick),
        (
            "ram_peak",
            value(&ls, "statics", 1) + value(&ls, "stack_peak", 1),
        ),
        ("ram_peak_link", value(&ls, "statics", 1) + stack_link),
        ("ram_statics", value(&ls, "statics", 1)),
        ("ram_stack", value(&ls, "stack_feed", 1)),
        ("ram_firmware", value(&ls, "firmware_struct", 1)),
        ("flash_code", flash_code),
        ("flash_blob", value(&ls, "blob", 1)),
    ]
    .into_iter()
    .collect();

    // The report.
    let mut r = String::new();
    let m = |x: u64| x as f64 / 1e6;
    writeln!(
        r,
        "== Cortex-M7 budget (QEMU mps2-an500, -icount shift=0; {secs:.1} s)"
    )
    .unwrap();
    writeln!(r, "calibration: {want}-instruction loop measured {got}").unwrap();
    writeln!(
        r,
        "ticks: {ticks:?} instructions; the model: {:.2} M MACs per tick",
        m(macs)
    )
    .unwrap();
    writeln!(
        r,
        "per tick: {:.1} M instructions = {:.2} insns/MAC all in (goal <= 25 M = 1.25/MAC; the 100 ms tick of a 480 MHz M7 holds ~48 M)",
        m(tick),
        tick as f64 / macs as f64
    )
    .unwrap();
    writeln!(
        r,
        "whole feed (frame in -> reply out) per frame kind, worst over its ticks (goal of issue 25: <= 16 M worst):"
    )
    .unwrap();
    for (k, hi, lo) in &kinds {
        writeln!(r, "  {k:<20} {:>7.3} M  (min {:.3} M)", m(*hi), m(*lo)).unwrap();
    }
    let lo = kinds.iter().map(|k| k.2).min().unwrap();
    writeln!(
        r,
        "  worst {:.3} M ({}), typical {:.3} M (committed noise), spread {:.3} M ({:+.1} % of the lowest)",
        m(worst.1),
        worst.0,
        m(typical),
        m(worst.1 - lo),
        100.0 * (worst.1 - lo) as f64 / lo as f64
    )
    .unwrap();
    writeln!(r, "per layer (probed tick {} instructions; each point charged with the work since the previous one):", value(&ls, "probed_tick", 2)).unwrap();
    let layers: Vec<(&str, u64)> = ls
        .iter()
        .filter(|w| w[0] == "layer")
        .map(|w| (w[1], w[2].parse().unwrap()))
        .collect();
    for (name, insns) in &layers {
        let cmsis = CMSIS_NN.iter().find(|c| c.0 == *name);
        match cmsis {
            Some((_, what, macs, per)) => writeln!(
                r,
                "  {name:<28} {:>8.2} M  {:>5.2} insn/MAC   CMSIS-NN {per:.2} ({what})",
                m(*insns),
                *insns as f64 / *macs as f64
            ),
            None => writeln!(r, "  {name:<28} {:>8.2} M", m(*insns)),
        }
        .unwrap();
    }
    let convs: u64 = layers
        .iter()
        .filter(|(n, _)| CMSIS_NN.iter().any(|c| c.0 == *n))
        .map(|l| l.1)
        .sum();
    writeln!(r, "  the four convs: {:.1} M (CMSIS-NN 40.2 M)", m(convs)).unwrap();
    writeln!(
        r,
        "RAM peak (bench mode): statics {} + deepest stack since reset {} = {} bytes (goal of issue 25: <= 128 KiB = 131072, an STM32H7's DTCM)",
        value(&ls, "statics", 1),
        value(&ls, "stack_peak", 1),
        measured["ram_peak"]
    )
    .unwrap();
    writeln!(
        r,
        "RAM peak (link mode): statics {} + stack high water since reset {stack_link} = {} bytes",
        value(&ls, "statics", 1),
        measured["ram_peak_link"]
    )
    .unwrap();
    writeln!(
        r,
        "RAM parts: statics {} + stack below the caller {} + Firmware {} = {} bytes (of which State {}, Scratch {})",
        measured["ram_statics"],
        measured["ram_stack"],
        measured["ram_firmware"],
        measured["ram_statics"] + measured["ram_stack"] + measured["ram_firmware"],
        value(&ls, "state", 1),
        value(&ls, "scratch", 1)
    )
    .unwrap();
    writeln!(
        r,
        "flash: code {} + blob {} bytes",
        measured["flash_code"], measured["flash_blob"]
    )
    .unwrap();
    eprint!("{r}");

    let file = common::repo().join("budget").join("m7.toml");
    if std::env::var_os("A3_BUDGET_UPDATE").is_some() {
        let mut t = String::from(
            "# Cortex-M7 budget of the committed default model (models/default/model.a3b), measured under QEMU\n\
             # mps2-an500 with -icount shift=0 by `scripts/budget.sh`\n\
             # (tests/tests/m7_budget.rs). The check fails when any figure grows by more than 2 %. Update on purpose\n\
             # with `scripts/budget.sh --update` and give the reason in the commit.\n",
        );
        for (k, what) in FIGURES {
            writeln!(t, "\n# {what}\n{k} = {}", measured[k]).unwrap();
            if *k == "feed_worst_insns" {
                writeln!(t, "# (worst frame kind when written: {})", worst.0).unwrap();
            }
        }
        std::fs::write(&file, t).unwrap();
        eprintln!("wrote {}", file.display());
        return;
    }
    let budget = read_budget(&std::fs::read_to_string(&file).expect("budget/m7.toml exists"));
    let mut over = Vec::new();
    for (k, _) in FIGURES {
        let b = *budget
            .get(*k)
            .unwrap_or_else(|| panic!("budget/m7.toml has no {k}"));
        let v = measured[k];
        let change = (v as f64 - b as f64) / b as f64;
        eprintln!(
            "budget {k:<14} {v:>10} vs {b:>10} ({:+.2} %)",
            100.0 * change
        );
        if change > GROWTH {
            over.push(format!("{k}: {v} > {b} + 2 %"));
        }
    }
    assert!(
        over.is_empty(),
        "over budget (budget/m7.toml; update on purpose with scripts/budget.sh --update): {over:?}"
    );
}
