"""MISRA C:2012 with cppcheck's add-on over the generated sources and c_runtime/, the network
(with and without --calibration), the AUTOSAR runnable (over its test RTE's header), the
DP routine and the eco-drive network's routine (with --calibration) and its AUTOSAR runnable,
in the arm, aarch64, portable and bare-metal (Cortex-M7) configurations: no finding against
a mandatory or required rule, and every advisory finding recorded in codegen/MISRA.md (and
every record still used)."""

import re
import subprocess
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "codegen" / "MISRA.md"

# The configurations, as the compilers of those targets predefine them.
CONFIGS = {
    "arm": ["-D__GNUC__", "-D__arm__", "-D__ARM_NEON"],
    "aarch64": ["-D__GNUC__", "-D__aarch64__", "-D__ARM_NEON"],
    "portable": ["-DECOGEAR_PORTABLE"],
    "cortex-m7": ["-D__GNUC__", "-D__arm__", "-D__ARM_FP=4", "-D__FP_FAST_FMAF",
                  "-D__ARM_ARCH=7", "-D__ARM_ARCH_PROFILE=77", "-D__ARM_FEATURE_FMA=1",
                  "-D__thumb2__", "-DECOGEAR_FPV5"],
}

# MISRA C:2012 (with Amendment 1) rules whose category is advisory; every other rule is
# required or mandatory and may not be deviated from here.
ADVISORY = {"1.2", "2.3", "2.4", "2.5", "2.6", "2.7", "4.2", "5.9", "8.7", "8.9", "8.11",
            "8.13", "10.5", "11.4", "11.5", "12.1", "12.3", "12.4", "13.3", "13.4", "15.1",
            "15.4", "15.5", "17.5", "17.8", "18.4", "18.5", "19.2", "20.1", "20.5", "20.10",
            "21.12"}

FINDING = re.compile(r"^(?P<file>[^:\n]+):(?P<line>\d+):\d+: .*\[misra-c2012-(?P<rule>[\d.]+)\]",
                     re.M)


def recorded_rules() -> dict[str, str]:
    """Rule -> where, from the deviation record's table (the rule number alone in the first
    cell)."""
    rows = {}
    for line in RECORD.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and re.fullmatch(r"\d+\.\d+", cells[0]):
            rows[cells[0]] = cells[1]
    return rows


def findings(src: Path, files: list[str], config: str) -> list[tuple[str, str, str]]:
    # include paths relative to src: a header reached by two spellings of its path counts
    # twice in the cross-file rules (5.6, 5.7, 8.5)
    rte = ["-Iautosar/test_rte"] if any("autosar/" in f for f in files) else []
    r = subprocess.run(["cppcheck", "--addon=misra", "--std=c99", "--platform=arm32-wchar_t4",
                        "-q", "-I.", "-Iruntime", *rte, *CONFIGS[config], *files],
                       cwd=src, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    # every line cppcheck prints must be a MISRA finding (its source line and caret
    # follow it): a misra-config finding, a cppcheck error or anything else fails here
    lines = r.stderr.splitlines()
    heads = [i for i, ln in enumerate(lines) if re.match(r"^[^ :\n][^:\n]*:\d+:\d+: ", ln)]
    context = {j for i in heads for j in (i + 1, i + 2)}
    unparsed = [ln for i, ln in enumerate(lines)
                if ln.strip() and i not in context and not FINDING.match(ln)]
    assert not unparsed, "cppcheck printed what is not a MISRA finding:\n" + \
        "\n".join(unparsed[:10])
    return [(m["rule"], m["file"], m["line"]) for m in FINDING.finditer(r.stderr)]


@pytest.fixture(scope="module")
def all_findings(host, dp_builds, trained_model, eco_model, tmp_path_factory):
    from .conftest import run_cli

    # the network with run-time calibration, and its AUTOSAR component
    cal = tmp_path_factory.mktemp("misra") / "cal"
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "host", "--out",
                str(cal), "--calibration", "--autosar")
    assert r.returncode == 0, r.stderr
    # the eco-drive routine with run-time calibration and its AUTOSAR component (without
    # --calibration the same text, the calibration's macros then naming constants)
    eco_swc = tmp_path_factory.mktemp("misra") / "eco"
    r = run_cli("ecogear-codegen", "--model", str(eco_model), "--target", "host", "--out",
                str(eco_swc), "--calibration", "--autosar")
    assert r.returncode == 0, r.stderr
    from concurrent.futures import ThreadPoolExecutor

    kinds = [("network", host, ["ecogear_controller.c", "ecogear_weights.c"]),
             ("network --calibration", cal, ["ecogear_controller.c", "autosar/ecogear_swc.c"]),
             ("dp", dp_builds["host"], ["ecogear_controller.c"]),
             ("eco-drive --calibration --autosar", eco_swc,
              ["ecogear_controller.c", "ecogear_weights.c", "autosar/ecogear_swc.c"])]

    def one_kind(kind):  # the configurations one after the other: cppcheck writes its dump
        _, src, files = kind  # files beside the sources
        # the weights files preprocess alike in every configuration (no conditional code
        # but their header's include guard), so they are checked in the first one only, with
        # the routine beside them for the cross-file rules: the add-on takes ~10 s per
        # configuration over the eco-drive network's 136 kB of constants
        weights = [f for f in files if f.endswith("_weights.c")]
        for f in weights:
            for part in (src / f, (src / f).with_suffix(".h")):
                text = part.read_text()
                conditionals = re.findall(r"^\s*#\s*(if|ifdef|ifndef|elif)\b.*$", text, re.M)
                assert len(conditionals) == (part.suffix == ".h"), (part, conditionals)
        first, *rest = CONFIGS
        return [findings(src, files, first)] + [
            findings(src, [f for f in files if f not in weights], config) for config in rest]

    with ThreadPoolExecutor(2) as pool:  # two folders at a time
        found = list(pool.map(one_kind, kinds))
    return {(kind[0], config): f for kind, fs in zip(kinds, found, strict=True)
            for config, f in zip(CONFIGS, fs, strict=True)}


def test_the_record_deviates_only_from_advisory_rules():
    rows = recorded_rules()
    assert rows, f"{RECORD}: no table rows"
    assert not set(rows) - ADVISORY, f"not advisory: {sorted(set(rows) - ADVISORY)}"


def test_no_finding_outside_the_deviation_record(all_findings):
    rows = recorded_rules()
    seen: Counter = Counter()
    bad = []
    for (kind, config), found in all_findings.items():
        for rule, file, line in found:
            seen[rule] += 1
            if rule not in rows:
                bad.append(f"{kind}/{config}: {file}:{line}: rule {rule}")
    unique = {(r, f, ln) for found in all_findings.values() for r, f, ln in found}
    print("findings by rule (unique locations over the configurations):",
          dict(Counter(r for r, _, _ in unique).most_common()))
    assert not bad, "\n".join(sorted(set(bad)))
    assert not set(rows) - set(seen), f"recorded but never found: {sorted(set(rows) - set(seen))}"
