"""Every CLI on bad input, through its entry function (in this process: conftest.run_main; in
a subprocess where the process itself matters: a missing file, a full disk): exit status 2,
one line on stderr naming the file and the field or line at fault, no traceback, and nothing
a previous run wrote is overwritten."""

import hashlib
import json
import resource
import shutil
import subprocess
from pathlib import Path

import pytest

from .conftest import run_cli, run_main

CSV_CASES = {
    "empty": ("time_s,speed_kmh\n", "need at least two data rows"),
    "no_bytes": ("", "line 1: empty file"),
    "header": ("a,b\n0,1\n1,2\n", "line 1: header needs time_s"),
    "nan": ("time_s,speed_kmh\n0,0\n1,nan\n2,3\n", "line 3: non-finite value"),
    "negative": ("time_s,speed_kmh\n0,0\n1,-3\n2,3\n", "line 3: negative speed"),
    "time": ("time_s,speed_kmh\n0,0\n2,3\n1,3\n", "line 4: time 1.0 does not increase"),
    "accel": ("time_s,speed_kmh\n0,0\n1,200\n2,0\n", "beyond +-10 m/s^2"),
    "text": ("time_s,speed_kmh\n0,0\n1,fast\n", "line 3"),
}

CONFIG_CASES = {
    "unknown_key": ("[training]\nepochz = 3\n", "training.epochz: unknown key"),
    "unknown_table": ("[trainer]\nepochs = 3\n", "trainer"),
    "malformed": ("[training\n", "invalid TOML"),
    "type": ('[training]\nepochs = "x"\n', "training.epochs: expected an integer"),
    "range": ("[training]\nepochs = 0\n", "training.epochs"),
    "cycle": ('[training]\ncycles = ["nowhere"]\n', "nowhere"),
}


def _one_line_error(r: subprocess.CompletedProcess, *needles: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert "Traceback" not in err and "\n" not in err, err
    assert ": error: " in err, err
    for n in needles:
        assert n in err, (n, err)


def _tree_digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture()
def previous(trained_model, tmp_path):
    """An output folder holding a previous run's artifacts, to check nothing is overwritten."""
    out = tmp_path / "previous"
    shutil.copytree(trained_model, out)
    return out, _tree_digest(out)


@pytest.mark.parametrize("case", sorted(CSV_CASES))
def test_bad_cycle_csv(case, tmp_path):
    body, needle = CSV_CASES[case]
    csv = tmp_path / f"{case}.csv"
    csv.write_text(body)
    out = tmp_path / "res.json"
    r = run_main("ecogear-eval", "--cycle", str(csv), "--controller", "rule", "--no-progress",
                "--json", str(out))
    _one_line_error(r, f"{case}.csv", needle)
    assert not out.exists()


@pytest.mark.parametrize("case", sorted(CONFIG_CASES))
def test_bad_config(case, tmp_path, previous):
    body, needle = CONFIG_CASES[case]
    toml = tmp_path / f"{case}.toml"
    toml.write_text(body)
    out, before = previous
    r = run_main("ecogear-train", "--config", str(toml), "--out", str(out), "--no-progress")
    _one_line_error(r, f"{case}.toml", needle)
    assert _tree_digest(out) == before


def test_missing_config_file(tmp_path):
    r = run_cli("ecogear-eval", "--config", str(tmp_path / "none.toml"))
    _one_line_error(r, "none.toml", "not found")


def _rehash(model: Path, name: str) -> None:
    m = json.loads((model / "manifest.json").read_text())
    m["files"][name] = hashlib.sha256((model / name).read_bytes()).hexdigest()
    (model / "manifest.json").write_text(json.dumps(m))


def _damage(model: Path, case: str) -> str:
    """Damages a copy of a model folder; returns what the message must name."""
    if case == "onnx_missing":
        (model / "model.onnx").unlink()
        return "model.onnx: missing"
    if case == "onnx_truncated":
        (model / "model.onnx").write_bytes((model / "model.onnx").read_bytes()[:200])
        return "model.onnx: SHA-256 does not match manifest.json"
    if case == "onnx_truncated_rehashed":
        (model / "model.onnx").write_bytes((model / "model.onnx").read_bytes()[:200])
        _rehash(model, "model.onnx")
        return "model.onnx: not a valid ONNX model"
    if case == "pt_truncated_rehashed":
        (model / "model.pt").write_bytes((model / "model.pt").read_bytes()[:500])
        _rehash(model, "model.pt")
        return "model.pt: not a readable ecogear model"
    if case == "weights_hash":
        m = json.loads((model / "manifest.json").read_text())
        m["weights_sha256"] = "0" * 64
        (model / "manifest.json").write_text(json.dumps(m))
        return "manifest.json: weights_sha256 does not match"
    if case == "manifest_missing":
        (model / "manifest.json").unlink()
        return "manifest.json: missing"
    if case == "manifest_garbage":
        (model / "manifest.json").write_text("{not json")
        return "manifest.json: not valid JSON"
    raise AssertionError(case)


MODEL_CASES = ["onnx_missing", "onnx_truncated", "onnx_truncated_rehashed",
               "pt_truncated_rehashed", "weights_hash", "manifest_missing", "manifest_garbage"]


@pytest.mark.parametrize("case", MODEL_CASES)
def test_damaged_model_folder(case, trained_model, host_out, tmp_path):
    model = tmp_path / "model"
    shutil.copytree(trained_model, model)
    needle = _damage(model, case)
    out, before = host_out
    r = run_main("ecogear-codegen", "--model", str(model), "--target", "host", "--out",
                 str(out))
    if case == "pt_truncated_rehashed":  # codegen reads only model.onnx and manifest.json
        assert r.returncode == 0, r.stderr
    else:
        _one_line_error(r, needle)
        assert _tree_digest(out) == before
    if case != "onnx_truncated_rehashed":  # the PyTorch controller does not read model.onnx
        r = run_main("ecogear-eval", "--controller", "nn", "--model", str(model),
                    "--no-progress")
        _one_line_error(r, needle)
    r = run_main("ecogear-bench", "--model", str(model), "--work", str(tmp_path / "w"))
    _one_line_error(r, needle)
    assert not (tmp_path / "w").exists()  # refused before anything is generated or built


@pytest.fixture()
def host_out(host, tmp_path):
    """A copy of the generated host project, to check a failed run leaves it as it was."""
    out = tmp_path / "gen"
    shutil.copytree(host, out)
    return out, _tree_digest(out)


def test_missing_model_folder(tmp_path):
    for prog in ("ecogear-codegen", "ecogear-bench"):
        args = ["--model", str(tmp_path / "nope")] + (
            ["--out", str(tmp_path / "o")] if prog == "ecogear-codegen" else [])
        _one_line_error(run_cli(prog, *args), "nope")


def test_output_path_is_a_file(trained_model, tmp_path):
    f = tmp_path / "file"
    f.write_text("mine")
    cases = [
        ("ecogear-train", "--out", str(f), "--epochs", "1", "--no-progress"),
        ("ecogear-codegen", "--model", str(trained_model), "--out", str(f)),
        ("ecogear-eval", "--controller", "rule", "--no-progress", "--json", str(f / "r.json")),
        ("ecogear-eval", "--controller", "rule", "--no-progress", "--plot", str(f)),
        ("ecogear-bench", "--model", str(trained_model), "--work", str(f)),
    ]
    for args in cases:
        _one_line_error(run_main(*args), str(f))
        assert f.read_text() == "mine"


def _limited(limit_bytes: int, *args: str) -> subprocess.CompletedProcess:
    """A CLI with RLIMIT_FSIZE: writes past the limit fail with EFBIG, as on a full disk
    (Python ignores SIGXFSZ, so the write returns the error)."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return run_cli(*args, preexec_fn=limit)


def test_full_disk(trained_model, tmp_path, previous, host_out):
    out, before = previous
    r = _limited(4000, "ecogear-train", "--out", str(out), "--epochs", "2", "--no-progress")
    _one_line_error(r, "cannot write", "File too large")
    assert _tree_digest(out) == before
    gen, gen_before = host_out
    r = _limited(4000, "ecogear-codegen", "--model", str(trained_model), "--target", "host",
                 "--out", str(gen), "--prefix", "other")
    _one_line_error(r, "cannot write", "File too large")
    assert _tree_digest(gen) == gen_before
    res = tmp_path / "res.json"
    r = _limited(200, "ecogear-eval", "--controller", "rule", "--no-progress", "--json",
                 str(res))
    _one_line_error(r, "res.json", "File too large")
    assert not res.exists()


@pytest.fixture()
def read_only_dir(tmp_path):
    """A read-only tmpfs (the tests run as root, for whom permission bits do not bind)."""
    d = tmp_path / "ro"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k,ro", "tmpfs", str(d)],
                       capture_output=True, text=True)
    assert r.returncode == 0, f"cannot mount a read-only tmpfs: {r.stderr}"
    yield d
    subprocess.run(["umount", str(d)], check=True)


def test_read_only_folder(trained_model, read_only_dir):
    ro = read_only_dir
    cases = [
        ("ecogear-train", "--out", str(ro / "m"), "--epochs", "1", "--no-progress"),
        ("ecogear-codegen", "--model", str(trained_model), "--out", str(ro / "g")),
        ("ecogear-eval", "--controller", "rule", "--no-progress", "--json", str(ro / "r.json")),
        ("ecogear-bench", "--model", str(trained_model), "--work", str(ro / "w")),
    ]
    for args in cases:
        _one_line_error(run_main(*args), "Read-only file system")
