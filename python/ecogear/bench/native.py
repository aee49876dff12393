"""Measurements of the generated C itself: the host benchmark executable (wall time, warm
and cold), x86 instructions per call under callgrind, and on a cross build (a target of
ecogear.codegen.targets) executed guest instructions per call under its emulator, per-window
counts, section sizes and stack."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import subprocess
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..codegen.targets import TARGETS
from ..errors import EcogearError

# qemu logs one line per executed guest instruction with these (checked against a TCG
# instruction-count plugin)
EXEC_LOG = ["-singlestep", "-d", "exec,nochain"]


def _run(cmd: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        raise EcogearError(f"{cmd[0]}: not installed (see README set-up)") from None
    except subprocess.TimeoutExpired:
        raise EcogearError(f"{' '.join(cmd)}: no exit after {timeout:g} s (hung, killed)") \
            from None
    if r.returncode != 0:
        raise EcogearError(f"{' '.join(cmd)} failed ({r.returncode}): "
                           f"{(r.stderr or r.stdout).strip()[-300:]}")
    return r


def host_timing(bench_exe: Path) -> dict:
    """The generated benchmark's JSON line (warm and cold ns per call, CPU, compiler, flags)."""
    r = _run([str(bench_exe)])
    return json.loads(r.stdout.strip().splitlines()[-1])


def callgrind_per_call(bench_exe: Path, calls: tuple[int, int] = (1000, 2000)) -> float:
    """x86 instructions per call: callgrind's Ir total for two call counts, differenced."""
    totals = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in calls:
            r = _run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg.out",
                      str(bench_exe), str(n), "--count-only"])
            m = re.search(r"Collected : (\d+)", r.stderr)
            if not m:
                raise EcogearError(f"callgrind printed no instruction total for {bench_exe}")
            totals.append(int(m.group(1)))
    return (totals[1] - totals[0]) / (calls[1] - calls[0])


EMULATOR_TIMEOUT_S = 900.0  # a program under qemu that runs longer has hung


def _trace(exe: Path, args: list[str], target: str, dfilter: str | None = None,
           stdin: Path | None = None, timeout: float = EMULATOR_TIMEOUT_S,
           log: list[str] = EXEC_LOG, only_exec: bool = True) -> Iterator[bytes]:
    """The lines of qemu's log (by default the single-step exec log, one line per executed
    guest instruction; only_exec: its "Trace" lines alone), streamed through a FIFO so
    nothing large touches disk. A program still running after `timeout` seconds is killed
    and reported."""
    extra = ["-dfilter", dfilter] if dfilter else []
    with tempfile.TemporaryDirectory() as tmp, \
            (open(stdin, "rb") if stdin is not None
             else contextlib.nullcontext(subprocess.DEVNULL)) as src:
        fifo = Path(tmp) / "exec.fifo"
        os.mkfifo(fifo)
        t = TARGETS[target]
        emulator = t.emulator
        try:
            proc = subprocess.Popen(t.command(str(exe), args, log + extra + ["-D", str(fifo)]),
                                    stdin=src, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE)
        except FileNotFoundError:
            raise EcogearError(f"{emulator[0]}: not installed (see README set-up)") from None
        fired = threading.Event()

        def kill() -> None:
            fired.set()
            proc.kill()

        watchdog = threading.Timer(timeout, kill)
        watchdog.start()
        try:
            with open(fifo, "rb") as f:
                for line in f:
                    if not only_exec or line.startswith(b"Trace"):
                        yield line
            code = proc.wait()
        finally:
            watchdog.cancel()
        if fired.is_set():
            raise EcogearError(f"{emulator[0]} {exe}: no exit after {timeout:g} s (hung, "
                               "killed)")
        if code != 0:
            raise EcogearError(f"{emulator[0]} {exe} failed ({code}): "
                               f"{proc.stderr.read().decode().strip()[-300:]}")


def single_step_count(exe: Path, args: list[str], target: str, stdin: Path | None = None
                      ) -> int:
    """Executed guest instructions of a whole run, one exec-log line per instruction
    (-singlestep): the brief's method, the reference qemu_instructions must equal."""
    return sum(1 for _ in _trace(exe, args, target, stdin=stdin))


def qemu_per_call(bench_exe: Path, target: str = "arm",
                  calls: tuple[int, int] = (16, 80)) -> float:
    """Executed guest instructions per call of the whole benchmark program (the routine plus
    the benchmark loop's few instructions), by differencing two call counts (calls k..n-1
    of the loop: window i % W for call i)."""
    counts = [qemu_instructions(bench_exe, [str(n), "--count-only"], target) for n in calls]
    return (counts[1] - counts[0]) / (calls[1] - calls[0])


def qemu_integrity_per_check(bench_exe: Path, target: str = "arm",
                             calls: tuple[int, int] = (1, 3)) -> float:
    """Executed guest instructions of one PREFIX_integrity() (the benchmark program's
    --integrity loop, two call counts differenced)."""
    counts = [qemu_instructions(bench_exe, [str(n), "--count-only", "--integrity"], target)
              for n in calls]
    return (counts[1] - counts[0]) / (calls[1] - calls[0])


def _symbols(nm: str, path: Path) -> list[tuple[int, int, str]]:
    out = _run([nm, "-S", "--defined-only", str(path)]).stdout
    syms = []
    for line in out.splitlines():
        p = line.split()
        if len(p) == 4 and p[2] in "tTW":
            syms.append((int(p[0], 16), int(p[1], 16), p[3]))
    return syms


def step_symbol(prefix: str, use_grade: bool) -> str:
    """The routine the benchmark calls: a grade model has no flat-road PREFIX_step."""
    return f"{prefix}_step_graded" if use_grade else f"{prefix}_step"


def controller_text_range(bench_exe: Path, lib: Path, prefix: str, target: str = "arm",
                          step: str | None = None) -> tuple[int, int, int]:
    """(start, end, entry of the step routine) of the controller's code in the static
    benchmark."""
    step = step or f"{prefix}_step"
    nm = TARGETS[target].tools + "nm"
    own = {s[2] for s in _symbols(nm, lib)}
    placed = [s for s in _symbols(nm, bench_exe) if s[2] in own]
    entry = [s[0] for s in placed if s[2] == step]
    if not placed or not entry:
        raise EcogearError(f"{bench_exe}: no {step} symbol")
    # Thumb code: symbol values may carry the low bit; qemu logs even PCs.
    return (min(s[0] for s in placed) & ~1, max(s[0] + s[1] for s in placed), entry[0] & ~1)


def _instruction_starts(exe: Path, lo: int | None, hi: int | None, target: str) -> np.ndarray:
    """The sorted addresses of every instruction in [lo, hi) of exe (None, None: all its
    code), as the target's own objdump decodes them (qemu's in_asm disassembler misreads some
    NEON encodings, so its listing only gives each block's byte range)."""
    span = [] if lo is None else [f"--start-address=0x{lo:x}", f"--stop-address=0x{hi:x}"]
    out = _run([TARGETS[target].tools + "objdump", "-d", *span, str(exe)]).stdout
    return np.array(sorted(int(m.group(1), 16)
                           for m in re.finditer(r"^\s+([0-9a-f]+):\t[0-9a-f]", out, re.M)))


_IN_ASM = re.compile(rb"^0x([0-9a-f]+):\s+((?:[0-9a-f]{2,8} ?)+?)\s{2}")
_TRACE_PC = re.compile(rb"\[[0-9a-f]+/([0-9a-f]+)/")
# each translated block of the filtered range listed once (in_asm), every execution of one
BLOCK_LOG = ["-d", "in_asm,exec,nochain"]


def _executed_blocks(exe: Path, args: list[str], target: str, dfilter: str | None,
                     stdin: Path | None, starts: np.ndarray) -> Iterator[tuple[int, int]]:
    """(start, instructions) of every translated block executed in a run (within dfilter's
    range if given). qemu logs every translated block (in_asm: its byte range) and every
    execution of one (exec, nochain); a block's instruction count comes from objdump's
    decoding of that range (`starts`)."""
    # a translated block's listing (in_asm) comes before its first execution: its size is
    # known when its Trace lines arrive; the listing's end is its last instruction's end
    size: dict[int, int] = {}
    first = end = -1
    for line in _trace(exe, args, target, dfilter, stdin, log=BLOCK_LOG, only_exec=False):
        if line.startswith(b"Trace"):
            if first >= 0:  # a listing without its blank line
                size[first] = int(np.searchsorted(starts, end) - np.searchsorted(starts, first))
                first = -1
            pc = int(_TRACE_PC.search(line).group(1), 16)
            yield pc, size[pc]
        elif (m := _IN_ASM.match(line)) is not None:
            addr = int(m.group(1), 16)
            first = addr if first < 0 else first
            end = addr + len(m.group(2).replace(b" ", b"")) // 2
        elif first >= 0 and not line.strip():  # the listing's end
            size[first] = int(np.searchsorted(starts, end) - np.searchsorted(starts, first))
            first = -1


def qemu_instructions(exe: Path, args: list[str], target: str,
                      stdin: Path | None = None) -> int:
    """Executed guest instructions of a whole run by block counting: the same count as
    single-stepping (single_step_count; checked in tests/test_bench.py), several times
    faster."""
    st = exe.stat()
    starts = _all_instruction_starts(str(exe), st.st_mtime_ns, st.st_size, target)
    return sum(n for _, n in _executed_blocks(exe, args, target, None, stdin, starts))


@functools.lru_cache(maxsize=16)
def _all_instruction_starts(exe: str, mtime_ns: int, size: int, target: str) -> np.ndarray:
    """Every instruction start of a whole program, once per build of it (a run's count
    decodes the static program's C library too: about a second)."""
    return _instruction_starts(Path(exe), None, None, target)


def qemu_per_window(bench_exe: Path, lib: Path, prefix: str, calls: int, target: str = "arm",
                    args: list[str] | None = None, stdin: Path | None = None,
                    step: str | None = None) -> np.ndarray:
    """Instructions executed inside the controller for each of `calls` consecutive calls of
    a static program for the target linking it (by default the benchmark: window i % W),
    split at each entry of PREFIX_step, by block counting over the controller's code (the
    same counts as single-stepping, -singlestep -d exec,nochain, one line per instruction;
    checked in tests/test_bench.py), about ten times faster."""
    lo, hi, entry = controller_text_range(bench_exe, lib, prefix, target, step)
    starts = _instruction_starts(bench_exe, lo, hi, target)
    args = [str(calls), "--count-only"] if args is None else args
    per_call: list[int] = []
    n = -1
    for pc, size in _executed_blocks(bench_exe, args, target, f"0x{lo:x}..0x{hi - 1:x}", stdin,
                                     starts):
        if pc == entry:
            if n >= 0:
                per_call.append(n)
            n = 0
        if n >= 0:
            n += size
    if n > 0:
        per_call.append(n)
    if len(per_call) != calls:
        raise EcogearError(f"{bench_exe}: expected {calls} calls in the exec log, "
                           f"found {len(per_call)}")
    return np.array(per_call)


def sections(lib: Path, target: str = "arm") -> dict[str, int]:
    """Bytes per section kind summed over the static library's objects."""
    out = _run([TARGETS[target].tools + "size", "-A", str(lib)]).stdout
    sizes = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    for line in out.splitlines():
        p = line.split()
        if len(p) >= 2 and p[1].isdigit():
            kind = p[0].lstrip(".").split(".")[0]
            if kind in sizes:
                sizes[kind] += int(p[1])
    return sizes


def max_stack(build_dir: Path, prefix: str, step: str | None = None) -> dict:
    """Worst-case stack of PREFIX_step: the deepest path through GCC's call graph with frame
    sizes (-fcallgraph-info=su, the .ci file of the controller's object). Refuses dynamic
    frames and calls out of the object (their stack would be unknown)."""
    cis = list(build_dir.rglob(f"{prefix}_controller.c.ci"))
    if not cis:
        raise EcogearError(f"{build_dir}: no {prefix}_controller.c.ci (GCC -fcallgraph-info)")
    text = cis[0].read_text()
    frames: dict[str, int] = {}
    unknown: set[str] = set()  # functions outside the object: refused if the step reaches one
    for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]+)"', text):
        m = re.search(r"\\n(\d+) bytes \((\w+)\)", label)
        if m is None:
            unknown.add(title)
            continue
        if m.group(2) != "static":
            raise EcogearError(f"{cis[0]}: {title} has a {m.group(2)} frame")
        frames[title] = int(m.group(1))
    calls: dict[str, list[str]] = {}
    for src, dst in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
        calls.setdefault(src, []).append(dst)

    def depth(fn: str, seen: tuple[str, ...]) -> int:
        if fn in seen:
            raise EcogearError(f"{cis[0]}: recursion through {fn}")
        if fn in unknown or fn not in frames:
            raise EcogearError(f"{cis[0]}: {seen[-1]} calls {fn}, outside the controller "
                               "(its stack is unknown)")
        return frames[fn] + max((depth(c, seen + (fn,)) for c in calls.get(fn, [])), default=0)

    step = step or f"{prefix}_step"
    if step not in frames:
        raise EcogearError(f"{cis[0]}: no {step}")
    return {"step_path_bytes": depth(step, ()),
            "frames": {k.rsplit(":", 1)[-1]: v for k, v in frames.items()}}
