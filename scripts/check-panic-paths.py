#!/usr/bin/env python3
"""Ratchet on the panic paths left in the Cortex-M7 firmware (optimised, fat-LTO ELF).

The strict proof is `firmware-m7/examples/panic_free.rs`: its panic handler calls an undefined symbol, so it links
only when no panic path survives. Until it links, this check keeps the count from growing: it disassembles the
firmware ELF, lists every function (outside core/compiler-builtins) that still calls the panic machinery
(core::panicking::*, bounds/slice-index/len-mismatch failures, unwrap/expect failures), and compares the list with
budget/m7-panic-paths.txt: a function not in the file is a new panic path and fails the check; one that is gone is
reported (remove it with --update).
Usage: check-panic-paths.py ELF [--update]
"""
import re, subprocess, sys, os

elf = sys.argv[1]
update = "--update" in sys.argv[2:]
listing = os.environ.get("PANIC_PATHS_FILE") or os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "budget", "m7-panic-paths.txt")
objdump = os.environ.get("OBJDUMP", "llvm-objdump")
out = subprocess.run([objdump, "-d", "--no-show-raw-insn", "-C", elf], capture_output=True, text=True, check=True).stdout

panic = re.compile(r"core::panicking|slice_index_fail|len_mismatch_fail|panic_bounds_check|unwrap_failed|expect_failed|rust_begin_unwind")
ours = re.compile(r"^(<)?(a3rnn_|postcard|heapless|serde|cobs|crc|nalgebra|bytemuck|micromath|cortex_m|_\$LT\$)")
calls = {}
cur = None
for line in out.splitlines():
    m = re.match(r"^[0-9a-f]+ <(.+)>:$", line)
    if m:
        cur = m.group(1)
        calls.setdefault(cur, set())
        continue
    if cur is None:
        continue
    m = re.search(r"\s(?:bl|blx|b|b\.w|b\w\w(?:\.w)?)\s+0x[0-9a-f]+ <([^>+]+)", line)
    if m and m.group(1) != cur:
        calls[cur].add(m.group(1))

def clean(name):
    # Drop the hash (`::h0123…`, `17h…E`), so the list survives rebuilds.
    name = re.sub(r"(::h|17h)[0-9a-f]{16}E?$", "", name)
    return name.replace("$LT$", "<").replace("$GT$", ">").replace("$u20$", " ").replace("$RF$", "&").replace("..", "::")

found = sorted({clean(f) for f, cs in calls.items()
                if ours.search(f) and not panic.search(f) and any(panic.search(c) for c in cs)})
if update:
    with open(listing, "w") as fh:
        fh.write("# Functions of the Cortex-M7 firmware that still call the panic machinery (scripts/check-panic-paths.py).\n")
        fh.write("# Rewritten by `scripts/check-panic-paths.py ELF --update`; it should only shrink.\n")
        fh.write("".join(f + "\n" for f in found))
    print(f"check-panic-paths: wrote {len(found)} functions to {listing}")
    sys.exit(0)
known = {l.strip() for l in open(listing) if l.strip() and not l.startswith("#")}
new = [f for f in found if f not in known]
gone = sorted(known - set(found))
print(f"check-panic-paths: {len(found)} functions of the firmware still have a panic path ({len(known)} allowed)")
for f in gone:
    print(f"  gone (remove it with --update): {f}")
if new:
    for f in new:
        print(f"  NEW panic path: {f}", file=sys.stderr)
    sys.exit(1)
