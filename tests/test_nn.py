import dataclasses
import json

import numpy as np
import onnxruntime as ort
import pytest
import torch

from ecogear.config import load_config
from ecogear.cycles import load_cycle
from ecogear.errors import EcogearError
from ecogear.nn.artifacts import load_model, save_artifacts
from ecogear.nn.data import problem_windows
from ecogear.nn.features import window_features
from ecogear.nn.loss import binary_penalty, relaxed_objective, training_costs, viterbi
from ecogear.nn.manifest import read_manifest
from ecogear.nn.model import GearNet
from ecogear.nn.spec import NetSpec
from ecogear.nn.train import _window_epoch, train
from ecogear.problem import CycleProblem, costs_from, sequence_objective
from ecogear.solvers.dp import solve_dp
from ecogear.vehicle import Vehicle

from .conftest import run_cli

SPEC = NetSpec(8, 2, (64, 64), 10.0, False)


def _short_cfg(epochs=40, preset="default", **training):
    cfg = load_config(preset=preset)
    t = dataclasses.replace(cfg.training, epochs=epochs, **training)
    return dataclasses.replace(cfg, training=t)


@pytest.fixture(scope="module")
def trained(trained_model):
    return trained_model


def test_shapes_and_layout():
    net = GearNet(SPEC)
    x = torch.zeros(5, SPEC.num_inputs)
    assert SPEC.num_inputs == 18
    assert net.logits(x).shape == (5, 8, 2)
    b = net(x)
    assert torch.allclose(b.sum(-1), torch.ones(5, 8))
    names = [f["name"] for f in SPEC.input_layout()]
    assert names == ["speed_mps", "accel_mps2", "gear_onehot"]
    g = NetSpec(8, 3, (32,), 10.0, True)
    assert g.num_inputs == 8 * 3 + 3 and GearNet(g)(torch.zeros(1, 27)).shape == (1, 8, 3)


def test_normalisation_is_inside_the_model():
    net = GearNet(SPEC)
    x = torch.randn(4, 18) * 10 + 3
    net.in_mean.copy_(torch.full((18,), 3.0))
    net.in_std.copy_(torch.full((18,), 10.0))
    ref = net.mlp((x - 3.0) / 10.0).reshape(-1, 8, 2)
    assert torch.allclose(net.logits(x), ref)


def test_features_layout(nedc_problem):
    w = nedc_problem.window(100)
    x = window_features(w.speed_mps[None], w.accel_mps2[None], np.array([1]), SPEC)
    assert np.allclose(x[0, :8], w.speed_mps) and np.allclose(x[0, 8:16], w.accel_mps2)
    assert x[0, 16:].tolist() == [0.0, 1.0]


def test_loss_equals_dp_objective_for_onehot_dp_solution(nedc_problem, costs):
    for t in (0, 60, 300, 900):
        w = nedc_problem.window(t)
        for gear in (0, 1):
            seq, obj = solve_dp(w.table.energy_j, w.table.allowed, gear, costs)
            b = torch.nn.functional.one_hot(torch.from_numpy(seq), 2).double()[None]
            e = torch.from_numpy(w.table.energy_j)[None]
            g0 = torch.nn.functional.one_hot(torch.tensor([gear]), 2).double()
            loss = relaxed_objective(b, e, g0, costs.shift_cost_j)
            assert float(loss) == pytest.approx(obj, rel=1e-12)
            assert float(binary_penalty(b)) == 0.0
            # the centred training cost differs from the objective by a per-window constant
            c = training_costs(w.table.energy_j, w.table.allowed, 1000.0, 5.0)
            const = np.where(w.table.allowed, w.table.energy_j, np.inf).min(1).sum()
            lc = relaxed_objective(b.float(), torch.from_numpy(c)[None], g0.float(),
                                   costs.shift_cost_j / 1000.0)
            assert float(lc) * 1000.0 + const == pytest.approx(obj, rel=1e-5, abs=1e-2)


def test_the_gear_targets_are_each_windows_exact_mpc():
    """viterbi() on a window's training costs gives the exact MPC's gears: the objective of
    solve_dp's sequence, on windows of a 4-gear truck's ARB transient from every gear."""
    cfg = load_config(preset="truck4")
    veh, costs = Vehicle(cfg), costs_from(cfg)
    p = CycleProblem(load_cycle("arb-transient", cfg.problem.dt_s, veh), veh, 8)
    ws = problem_windows(p, 4)
    keep = np.flatnonzero(ws.allowed.any(-1).all(-1))[::5]  # some gear drives every step
    scale = 10_000.0
    c = training_costs(ws.energy[keep], ws.allowed[keep], scale, 1e9)  # uncapped
    got = viterbi(torch.from_numpy(c), torch.full((len(keep), 8), costs.shift_cost_j / scale),
                  torch.eye(4)[torch.from_numpy(ws.gear[keep])]).numpy()
    assert len(keep) > 400 and len({tuple(g) for g in got}) > 20
    for w, seq in zip(keep, got, strict=True):
        _, obj = solve_dp(ws.energy[w], ws.allowed[w], int(ws.gear[w]), costs)
        mine = sequence_objective(ws.energy[w], seq, int(ws.gear[w]), costs.shift_cost_j)
        assert mine == pytest.approx(obj, rel=1e-6, abs=1e-3), w


def test_the_window_loss_charges_the_gear_targets_cross_entropy():
    """With training.gear_target_weight the window epoch's loss is the relaxed cost plus the
    binary penalty minus the weight times the mean log-probability of the target gears."""
    torch.manual_seed(0)
    n = 32
    x, c = torch.randn(n, 18), torch.rand(n, 8, 2)
    g0 = torch.eye(2)[torch.randint(2, (n,))]
    best = torch.randint(2, (n, 8))
    tc = dataclasses.replace(load_config().training, batch_size=n, gear_target_weight=3.0)
    net = GearNet(SPEC)
    z = 4.0 * net.logits(x).detach()
    b = torch.softmax(z, -1)
    want = (relaxed_objective(b, c, g0, 1.5) + 0.2 * binary_penalty(b)
            - 3.0 * torch.log_softmax(z, -1).gather(-1, best[..., None])[..., 0].mean(-1))
    opt = torch.optim.SGD(net.parameters(), lr=0.0)
    got = _window_epoch(net, opt, x, c, g0, torch.Generator().manual_seed(0), tc, 1.5, 4.0,
                        0.2, best)
    assert got == pytest.approx(float(want.mean()), rel=1e-5)
    plain = _window_epoch(net, opt, x, c, g0, torch.Generator().manual_seed(0), tc, 1.5, 4.0,
                          0.2)
    assert plain == pytest.approx(float((want + 3.0 * torch.log_softmax(z, -1).gather(
        -1, best[..., None])[..., 0].mean(-1)).mean()), rel=1e-5)


def test_training_costs_cap_disallowed():
    e = np.array([[[100.0, 2e6], [50.0, 0.0]]])
    a = np.array([[[True, True], [False, True]]])
    c = training_costs(e, a, 1000.0, 5.0)
    assert c.tolist() == [[[0.0, 5.0], [5.0, 0.0]]]


def test_softargmax_gradients_exist():
    net = GearNet(SPEC)
    x = torch.randn(16, 18)
    b = net(x)
    loss = (relaxed_objective(b, torch.rand(16, 8, 2), torch.eye(2)[torch.zeros(16).long()], 1.5)
            + 0.05 * binary_penalty(b)).mean()
    loss.backward()
    for p in net.parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0


def test_windows_cover_every_gear(nedc_problem):
    ws = problem_windows(nedc_problem, 2)
    assert len(ws) == 2 * nedc_problem.num_steps
    assert ws.energy.shape == (len(ws), 8, 2)
    assert np.allclose(ws.speed[2 * 50], nedc_problem.window(50).speed_mps)
    assert ws.gear[:4].tolist() == [0, 1, 0, 1]


@pytest.mark.slow
def test_same_seed_same_weights():
    cfg = _short_cfg(epochs=3, preset="paper")
    a, b = train(cfg, show_progress=False).net, train(cfg, show_progress=False).net
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        assert torch.equal(pa, pb)
    c = train(dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, seed=1)),
              show_progress=False).net
    assert not torch.equal(a.mlp[0].weight, c.mlp[0].weight)


def test_short_training_beats_the_shift_schedule(trained):
    """Even 60 epochs drive NEDC and UDDS in closed loop better than the default shift
    schedule (rule: +0.21 % and +1.53 % above the exact MPC); a broken training does not."""
    from ecogear.cycles import load_cycle
    from ecogear.nn.controller import NNController
    from ecogear.problem import CycleProblem, costs_from
    from ecogear.sim import simulate
    from ecogear.solvers.rules import RuleController, RuleParams
    from ecogear.vehicle import Vehicle

    cfg = load_config()
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    net, manifest = load_model(trained)
    rule = RuleController(vehicle, RuleParams.from_config(cfg.rules))
    for name in ("nedc", "udds"):
        p = CycleProblem(load_cycle(name), vehicle, 8)
        nn = simulate(p, NNController(net, manifest["controller"]["shift_margin"]), costs)
        assert nn.objective_j < simulate(p, rule, costs).objective_j, name
        assert nn.disallowed_steps == 0


def test_onnx_parity_on_all_evaluation_windows(trained):
    from ecogear.cycles import load_cycle
    from ecogear.problem import CycleProblem
    from ecogear.vehicle import Vehicle

    net, manifest = load_model(trained)
    sess = ort.InferenceSession(str(trained / "model.onnx"), providers=["CPUExecutionProvider"])
    vehicle = Vehicle(load_config())
    worst, near_ties, total = 0.0, 0, 0
    for name in ("nedc", "wltc3b", "udds"):
        ws = problem_windows(CycleProblem(load_cycle(name), vehicle, 8), 2)
        x = window_features(ws.speed, ws.accel, ws.gear, net.spec, ws.grade)
        with torch.no_grad():
            ref = net.logits(torch.from_numpy(x)).numpy()
            ref_b = net(torch.from_numpy(x)).numpy()
        logits, b = sess.run(["logits", "b"], {"x": x})
        worst = max(worst, float(np.abs(logits - ref).max()))
        assert np.abs(b - ref_b).max() < 1e-5
        top2 = np.sort(ref, axis=-1)
        margin = top2[..., -1] - top2[..., -2]
        clear = margin > 1e-5
        near_ties += int((~clear).sum())
        total += margin.size
        assert (np.argmax(logits, -1)[clear] == np.argmax(ref, -1)[clear]).all()
    assert worst <= 1e-5, worst
    assert near_ties < total * 1e-3


def test_artifacts_and_manifest(trained, tmp_path):
    m = read_manifest(trained)
    assert m["input"]["size"] == 18 and m["onnx_opset"] == 17
    assert [o["name"] for o in m["outputs"]] == ["logits", "b"]
    assert m["training"]["epochs"] == 60
    import onnx

    model = onnx.load(str(trained / "model.onnx"))
    assert {n.op_type for n in model.graph.node} == {"Gemm", "Tanh", "Reshape", "Mul", "Softmax"}
    assert len(model.functions) == 0
    # a damaged artifact is refused, naming the file
    bad = tmp_path / "m"
    bad.mkdir()
    for f in ("model.pt", "model.onnx", "manifest.json"):
        (bad / f).write_bytes((trained / f).read_bytes())
    (bad / "model.onnx").write_bytes((trained / "model.onnx").read_bytes()[:100])
    with pytest.raises(EcogearError, match="model.onnx: SHA-256 does not match"):
        read_manifest(bad)
    (bad / "manifest.json").unlink()
    with pytest.raises(EcogearError, match="manifest.json: missing"):
        read_manifest(bad)


def test_eval_nn_controller_cli(trained, tmp_path):
    out = tmp_path / "r.json"
    r = run_cli("ecogear-eval", "--model", str(trained), "--controller", "dp", "--controller",
                "nn", "--controller", "rule", "--json", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    nn = json.loads(out.read_text())["cycles"]["nedc"]["controllers"]["nn"]
    assert nn["disallowed_steps"] == 0
    assert {"gap_to_dp_pct", "differs_from_dp", "saving_vs_rule_pct"} <= set(nn)
    r = run_cli("ecogear-eval", "--controller", "nn")
    assert r.returncode == 2 and "needs --model DIR" in r.stderr


@pytest.mark.slow
def test_restarts_keep_the_seed_that_drives_the_training_cycles_best(tmp_path):
    """training.restarts trains from seed, seed + 1000, ... and keeps the lowest mean
    closed-loop gap on the training cycles: the kept net is that seed's own training, bit
    for bit, and the extra restarts' checkpoints are gone."""
    cfg = _short_cfg(epochs=3, preset="paper", restarts=3, seed=7)
    ck = tmp_path / "checkpoint.pt"
    res = train(cfg, show_progress=False, checkpoint=ck)
    runs = res.metrics["restarts"]
    assert [r["seed"] for r in runs] == [7, 1007, 2007]
    scores = [r["training_score_pct"] for r in runs]
    assert len(set(scores)) == 3  # three draws, not one three times
    kept = scores.index(min(scores))
    assert res.metrics["seed"] == runs[kept]["seed"]
    assert res.metrics["training_score_pct"] == min(scores)
    alone = train(_short_cfg(epochs=3, preset="paper", seed=runs[kept]["seed"]),
                  show_progress=False).net
    for pa, pb in zip(res.net.state_dict().values(), alone.state_dict().values(), strict=True):
        assert torch.equal(pa, pb)
    assert ck.is_file()  # the first restart's is the caller's, as without restarts
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


@pytest.mark.slow
def test_train_out_is_a_file(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    r = run_cli("ecogear-train", "--out", str(f), "--epochs", "1", "--no-progress")
    assert r.returncode == 2 and "exists and is not a folder" in r.stderr
    assert f.read_text() == "x"


def test_save_refuses_file_target(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(EcogearError, match=r"--out: .*/f exists and is not a folder"):
        save_artifacts(f, GearNet(SPEC), load_config(), {}, {})
    assert f.read_text() == "x"


def test_sequence_objective_helper():
    e = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert sequence_objective(e, np.array([1, 0]), 0, 10.0) == 2.0 + 3.0 + 20.0


def test_rollout_loss_is_the_closed_loop_cost_of_the_decisions(nedc_problem):
    """A net that always answers gear 1 (saturated logits): the rollout loss is the true
    first-step costs of the decisions, one shift from gear 0, and the relaxed plan of the
    window after the last decision, averaged over the decisions."""
    from ecogear.nn.rollout import rollout_data, rollout_loss

    spec = NetSpec(8, 2, (4,), 10.0, False)
    net = GearNet(spec)
    with torch.no_grad():
        for lin in net.linear_layers():
            lin.weight.zero_()
            lin.bias.zero_()
        net.linear_layers()[-1].bias.copy_(torch.tensor([0.0, 20.0] * 8))
    steps, shift = 5, 1.5
    data = rollout_data([nedc_problem], False, steps, 1000.0, 5.0)  # the car's scales
    starts = torch.tensor([100, 700])
    gear0 = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    with torch.no_grad():
        loss = float(rollout_loss(net, data, starts, gear0, steps, shift, 0.0))
    want = []
    for s in starts.tolist():
        step_costs = sum(float(data.step_cost[s + k, 1]) for k in range(steps))
        terminal = float(data.window_cost[s + steps, :, 1].sum())
        want.append((step_costs + shift + terminal) / (steps + 1))
    assert loss == pytest.approx(np.mean(want), rel=1e-5)
    # and a gear-0 policy from gear 0 pays no shift: the loss moves by the shift cost
    net.linear_layers()[-1].bias.data = torch.tensor([20.0, 0.0] * 8)
    with torch.no_grad():
        zero = float(rollout_loss(net, data, starts, gear0, steps, shift, 0.0))
    want0 = np.mean([(sum(float(data.step_cost[s + k, 0]) for k in range(steps))
                      + float(data.window_cost[s + steps, :, 0].sum())) / (steps + 1)
                     for s in starts.tolist()])
    assert zero == pytest.approx(want0, rel=1e-5)


def test_a_vehicle_that_cannot_drive_its_training_cycle_is_refused():
    """A 3 kW motor cannot follow NEDC (480 of its 1180 steps in no gear): training refuses
    it, naming the cycle, instead of learning from what is left; the presets pass."""
    from ecogear.cycles import load_cycle
    from ecogear.nn.data import refuse_undrivable
    from ecogear.problem import CycleProblem
    from ecogear.vehicle import Vehicle

    cfg = load_config()
    weak = dataclasses.replace(cfg, motor=dataclasses.replace(cfg.motor, peak_power_w=3000.0))
    for c, ok in ((cfg, True), (weak, False)):
        v = Vehicle(c)
        problems = [CycleProblem(load_cycle(n, 1.0, v), v, 8) for n in c.training.cycles]
        if ok:
            refuse_undrivable(problems)
        else:
            with pytest.raises(EcogearError, match=r"training.cycles\[0\]: 'nedc': 480 of 1180 "
                                                   "steps are beyond the vehicle"):
                refuse_undrivable(problems)
