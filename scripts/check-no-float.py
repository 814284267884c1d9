#!/usr/bin/env python3
"""Prove the fixed-point step does no floating-point arithmetic on Cortex-M7.

Disassembles the runtime's thumbv7em-none-eabihf release rlib, walks the call
graph from `a3rnn_runtime::step::step` (every function it can reach through
direct calls, across codegen units), and fails if any reachable function holds
a VFP/FPU instruction (`v*` mnemonics: vadd, vmov, vldr, vcvt, vpush, ...) or
calls a soft-float helper (`__aeabi_f*`, `__aeabi_d*`, `__*sf*`, `__*df*`, libm).
Usage: check-no-float.py RLIB [ROOT_SYMBOL_REGEX]  (the second argument is for checking the check)
"""
import re, subprocess, sys, tempfile, os, glob

rlib = sys.argv[1]
root_pat = re.compile(sys.argv[2] if len(sys.argv) > 2 else r"a3rnn_runtime4step4step17h")
soft = re.compile(r"^(__aeabi_[fd]|__aeabi_[il]2[fd]|__aeabi_[fd]2|__(add|sub|mul|div|neg|cmp|eq|ne|lt|le|gt|ge|unord|extend|trunc|fix|float)\w*[sd]f\d|sqrtf?$|expf?$|logf?$|powf?$|floorf?$|ceilf?$|roundf?$|fmodf?$|libm)")
objdump = os.environ.get("OBJDUMP", "llvm-objdump")

funcs = {}      # symbol -> list of mnemonics
calls = {}      # symbol -> set of callee symbols
with tempfile.TemporaryDirectory() as d:
    subprocess.run(["ar", "x", os.path.abspath(rlib)], cwd=d, check=True)
    for obj in sorted(glob.glob(os.path.join(d, "*.o"))):
        out = subprocess.run([objdump, "-dr", "--no-show-raw-insn", obj],
                             capture_output=True, text=True, check=True).stdout
        cur = None
        for line in out.splitlines():
            m = re.match(r"^[0-9a-f]+ <(.+)>:$", line)
            if m:
                cur = m.group(1)
                funcs.setdefault(cur, [])
                calls.setdefault(cur, set())
                continue
            if cur is None:
                continue
            r = re.search(r"R_ARM_THM_(?:CALL|JUMP24|JUMP19)\s+(\S+)", line)
            if r:
                calls[cur].add(r.group(1))
                continue
            m = re.match(r"^\s+[0-9a-f]+:\s+(\S+)", line)
            if m:
                funcs[cur].append(m.group(1))
                b = re.search(r"\bbl?\S*\s+0x[0-9a-f]+ <([^+>]+)", line)
                if b:
                    calls[cur].add(b.group(1))

roots = [s for s in funcs if root_pat.search(s)]
if not roots:
    sys.exit(f"check-no-float: no a3rnn_runtime::step::step symbol in {rlib}")
seen, todo, bad = set(), list(roots), []
while todo:
    s = todo.pop()
    if s in seen:
        continue
    seen.add(s)
    if soft.search(s):
        bad.append(f"calls soft-float helper {s}")
        continue
    for mn in funcs.get(s, []):
        if mn.startswith("v"):
            bad.append(f"{s}: FPU instruction {mn}")
            break
    todo.extend(calls.get(s, ()))
defined = sum(1 for s in seen if s in funcs)
if bad:
    print("check-no-float: floating point in the step's call graph:", *sorted(set(bad)), sep="\n  ")
    sys.exit(1)
print(f"check-no-float: ok: {defined} functions reachable from runtime::step::step, "
      f"{len(seen) - defined} external (none soft-float), no FPU instruction")
