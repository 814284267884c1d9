#!/usr/bin/env python3
"""Where the panic paths of a Cortex-M7 build are (optimised, fat-LTO ELF): the diagnostic of the link-time proof.

The proofs are `firmware-m7/examples/panic_free_step.rs` (boot's checks, `Plan::new`, `step`) and
`firmware-m7/examples/panic_free.rs` (the whole firmware): their panic handler calls an undefined symbol, so they
link only when no panic path survives the optimiser (`scripts/test.sh` builds both, and each once with a deliberate
panic that must fail). When one stops linking, link it with the symbol defined and ask this script where the calls
are:

    cargo rustc --release --manifest-path firmware-m7/Cargo.toml --target thumbv7em-none-eabihf \\
        --target-dir target --example panic_free -- -C link-arg=--defsym=a3rnn_firmware_m7_has_a_panic_path=0
    python3 scripts/check-panic-paths.py target/thumbv7em-none-eabihf/release/examples/panic_free --where

It disassembles the ELF and lists every function (outside the panic machinery itself) that calls the machinery
(core::panicking::*, bounds/slice-index/len-mismatch failures, unwrap/expect failures); `--where` adds, per call,
its inlined frames in this repository's sources (`llvm-addr2line -i`), innermost first. Exit 1 if any is found.
Usage: check-panic-paths.py ELF [--where]
"""
import re, subprocess, sys, os

elf = sys.argv[1]
where = "--where" in sys.argv[2:]
objdump = os.environ.get("OBJDUMP", "llvm-objdump")
out = subprocess.run([objdump, "-d", "--no-show-raw-insn", "-C", elf], capture_output=True, text=True, check=True).stdout

panic = re.compile(r"core::panicking|slice_index_fail|len_mismatch_fail|panic_bounds_check|unwrap_failed|expect_failed|rust_begin_unwind")
sites = {}
cur = None
for line in out.splitlines():
    m = re.match(r"^[0-9a-f]+ <(.+)>:$", line)
    if m:
        cur = m.group(1)
        continue
    if cur is None or panic.search(cur):
        continue
    m = re.search(r"\s(?:bl|blx|b|b\.w|b\w\w(?:\.w)?)\s+0x[0-9a-f]+ <([^>+]+)", line)
    if m and m.group(1) != cur and panic.search(m.group(1)):
        sites.setdefault(cur, []).append(line.split(":")[0].strip())


def clean(name):
    # Drop the hash (`::h0123…`, `17h…E`).
    name = re.sub(r"(::h|17h)[0-9a-f]{16}E?$", "", name)
    return name.replace("$LT$", "<").replace("$GT$", ">").replace("$u20$", " ").replace("$RF$", "&").replace("..", "::")


def site_frames(addrs):
    """Per address, the inlined frames in this repository's sources, innermost first: (function, path:line)."""
    symbolizer = os.environ.get("ADDR2LINE", "llvm-addr2line")
    text = subprocess.run([symbolizer, "-a", "-i", "-f", "-C", "-e", elf] + ["0x" + a for a in addrs],
                          capture_output=True, text=True, check=True).stdout
    result = []
    for block in re.split(r"^0x[0-9a-f]+\n", text, flags=re.M)[1:]:
        lines = block.strip().split("\n")
        own = []
        for fn, loc in [(lines[i], lines[i + 1]) for i in range(0, len(lines) - 1, 2)]:
            m = re.search(r"((?:runtime|firmware-sim|firmware-m7)/(?:src|examples)/[^ :]+):(\d+)", loc)
            if m:
                name = re.sub(r"::h[0-9a-f]{16}$", "", fn).rsplit("::", 1)[-1]
                own.append((name, f"{m.group(1)}:{m.group(2)}"))
        result.append(own)
    return result


for f, addrs in sorted(sites.items()):
    print(f"{clean(f)}: {len(addrs)} call(s) to the panic machinery")
    if where:
        seen = {}
        for own in site_frames(addrs):
            key = " <- ".join(f"{n} {loc}" for n, loc in own[:3]) or "? (no frame in this repository)"
            seen[key] = seen.get(key, 0) + 1
        for k, n in seen.items():
            print(f"  {n}x {k}")
print(f"check-panic-paths: {len(sites)} functions with a panic path in {elf}")
sys.exit(1 if sites else 0)
