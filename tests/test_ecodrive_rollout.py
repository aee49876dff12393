"""The eco-drive network's closed-loop sequence training (ecogear.ecodrive.rollout): a
rollout of no steps is the window loss, and a rollout drives the speeds the closed loop
drives (the same shield), with finite gradients."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ecogear.config import load_config
from ecogear.cycles import KMH
from ecogear.ecodrive import rollout
from ecogear.ecodrive.loss import StepModel, Weights
from ecogear.ecodrive.mission import mission_from_route
from ecogear.ecodrive.net import EcoNetController
from ecogear.ecodrive.physics import DistanceModel
from ecogear.ecodrive.setup import EcoSetup
from ecogear.ecodrive.sim import simulate
from ecogear.ecodrive.train import _Batch, _loss, spec_for
from ecogear.ecodrive.windows import make_windows
from ecogear.nn.model import GearNet
from ecogear.route import Route
from ecogear.solvers.ecomap import EcoMapParams, EcoMapTable
from ecogear.vehicle import Vehicle


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(preset="truck4")
    cfg = dataclasses.replace(cfg, problem=dataclasses.replace(cfg.problem, kind="ecodrive"))
    veh = Vehicle(cfg)
    s = EcoSetup(cfg, veh, DistanceModel(veh, cfg.ecodrive.step_m),
                 EcoMapParams(4.0, 0.0, 1), EcoMapTable(veh))
    # rolling hills and a lower limit ahead: the controller has authority everywhere
    d = np.arange(0.0, 8001.0, 250.0)
    grade = 0.03 * np.sin(d / 900.0)
    limit = np.where((d > 5000) & (d < 6000), 70.0, 90.0) * KMH
    route = Route("hills", d, limit, grade, np.zeros(len(d)), flying=True)
    mission = mission_from_route(route, cfg, veh.top_speed_mps)
    torch.manual_seed(3)
    net = GearNet(spec_for(cfg, veh.num_gears))
    # a network whose speed output moves with its inputs (random weights are near 0.5), and
    # which now and then asks for the lowest gear, too fast for it (the shield regears)
    with torch.no_grad():
        net.mlp[-1].weight.mul_(20.0)
        net.mlp[-1].bias[0] += 5.0
    return s, mission, net.eval()


def _tiny(s0, **fields):
    """The setup with a training of seconds: two short synthetic roads, one to score on."""
    e = dataclasses.replace(
        s0.cfg.ecodrive, epochs=2, rounds=2, synthetic_routes=2, synthetic_length_m=3000.0,
        validation_routes=1, windows_per_point=1, training_routes=(), **fields)
    return dataclasses.replace(s0, cfg=dataclasses.replace(s0.cfg, ecodrive=e))


def _model(s):
    e = s.cfg.ecodrive
    return StepModel.of(s.vehicle, e.step_m), Weights(
        e.band_penalty_j_per_mps, s.cfg.problem.shift_cost_j, e.terminal_ke_weight, 1e4)


@pytest.mark.parametrize("w_gear", [0.0, 100.0])
def test_a_rollout_of_no_steps_is_the_window_loss(setup, w_gear):
    """With the gears' cross-entropy too (its weight in both)."""
    s, mission, net = setup
    model, w = _model(s)
    rng = np.random.default_rng(0)
    pts = np.arange(0, 100, 7)
    speeds = rng.uniform(20.0, 23.0, len(pts))
    gears = rng.integers(0, s.vehicle.num_gears, len(pts))
    ws = make_windows(s, [mission], [pts], rng, [(speeds, gears, 9.0e4)])
    assert len(ws) == len(pts)
    bt = _Batch.of_windows(ws, s.vehicle.num_gears)
    k, w_bin = torch.tensor(10.0), torch.tensor(0.2)
    idx = torch.arange(len(pts))
    with torch.no_grad():
        window = _loss(net, model, w, bt.take(idx), k, w_bin, torch.tensor(1.0), w_gear)
        rd = rollout.roads(s, [mission])
        roll = rollout.rollout_loss(net, model, w, rd, torch.from_numpy(pts),
                                    torch.from_numpy(speeds.astype(np.float32)),
                                    torch.from_numpy(gears), torch.full((len(pts),), 9.0e4),
                                    0, 10.0, 0.2, w_gear=w_gear)
        plain = _loss(net, model, w, bt.take(idx), k, w_bin, torch.tensor(1.0))
    assert float(roll) == pytest.approx(float(window), rel=1e-5)
    if w_gear:  # the random network's gears are not the windows' best
        assert float(window) > float(plain) + 1.0


def test_a_rollout_drives_what_the_closed_loop_drives(setup):
    s, mission, net = setup
    model, w = _model(s)
    time_w = 9.0e4
    r = simulate(mission, EcoNetController(net, time_w), s.cfg, s.model, s.driver())
    # the shield's clipping and regearing are exercised
    assert r.engaged.all() and r.clipped > 0 and r.regeared > 0
    gears = np.concatenate([[r.gears[0]], r.gears[:-1]])  # the gear engaged at each point
    rd = rollout.roads(s, [mission])
    length = 40
    point, v0, gear, tw, handover = rollout.starts(rd, [mission], length,
                                                   [(r.speeds[:-1], gears, time_w)])
    assert len(point) == mission.num_steps - length and (handover == length + 1).all()
    chosen = torch.tensor([0, 25, 70])
    trace: list[torch.Tensor] = []
    loss = rollout.rollout_loss(net, model, w, rd, point[chosen], v0[chosen], gear[chosen],
                                tw[chosen], length, 10.0, 0.2, trace)
    driven = torch.stack(trace, dim=1).numpy()  # (starts, steps, (speed, gear))
    for row, p in enumerate(point[chosen].numpy()):
        want = r.speeds[p + 1: p + 1 + length]
        assert np.abs(driven[row, :, 0] - want).max() < 2e-3 * KMH, p
        assert (driven[row, :, 1] == r.gears[p: p + length]).all(), p
    loss.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(float(g.abs().max()) > 0 for g in grads)


def _stop_mission(s):
    """8 km of ±2 % waves with a stop of 10 s at 5 km."""
    d = np.arange(0.0, 8001.0, 250.0)
    target = np.where(d == 5000.0, 0.0, 90.0 * KMH)
    stand = np.where(d == 5000.0, 10.0, 0.0)
    route = Route("stop", d, target, 0.02 * np.sin(d / 700.0), stand, flying=True)
    return mission_from_route(route, s.cfg, s.vehicle.top_speed_mps)


def test_the_approaches_to_a_stop_are_repeated_among_the_starts(setup):
    """Starts whose window reaches a handover (here: those whose horizon sees the stop, up
    to the first point without authority) come 1 + approach_repeat times, every other start
    once."""
    s, _, net = setup
    mission = _stop_mission(s)
    r = simulate(mission, EcoNetController(net, 9.0e4), s.cfg, s.model, s.driver())
    states = [(r.speeds[:-1], np.concatenate([[r.gears[0]], r.gears[:-1]]), 9.0e4)]
    rd = rollout.roads(s, [mission])
    first_off = int(np.flatnonzero(~rd.engaged)[0])
    once = rollout.starts(rd, [mission], 20, states)[0].numpy()
    point = rollout.starts(rd, [mission], 20, states, approach_repeat=2)[0].numpy()
    seen = np.bincount(point, minlength=mission.num_steps)
    stop = round(5000.0 / mission.step_m)
    p = np.arange(mission.num_steps)
    near = (p + s.horizon >= stop) & (p < first_off)
    assert near[once].sum() == first_off - (stop - s.horizon) > 20  # all of them are starts
    assert (seen[once] == np.where(near[once], 3, 1)).all()
    assert seen.sum() == len(once) + 2 * near.sum()


def test_a_rollout_that_reaches_a_stop_ends_there(setup):
    """It drives the closed loop's steps up to the last point with authority and books the
    kinetic energy it hands over to the driver model at κ, whatever its length."""
    s, _, net = setup
    model, w = _model(s)
    mission = _stop_mission(s)
    time_w = 9.0e4
    r = simulate(mission, EcoNetController(net, time_w), s.cfg, s.model, s.driver())
    gears = np.concatenate([[r.gears[0]], r.gears[:-1]])
    rd = rollout.roads(s, [mission])
    first_off = int(np.flatnonzero(~rd.engaged)[0])  # the driver takes over there
    assert 90 < first_off < 100 and r.engaged[:first_off].all()
    got = {}
    for length in (30, 45):
        point, v0, gear, tw, handover = rollout.starts(rd, [mission], length,
                                                       [(r.speeds[:-1], gears, time_w)])
        near = torch.nonzero((point >= first_off - 25) & (point < first_off))[:, 0]
        assert len(near) == 25 and (handover[near] == first_off - point[near]).all()
        trace: list[torch.Tensor] = []
        with torch.no_grad():
            loss = rollout.rollout_loss(net, model, w, rd, point[near], v0[near], gear[near],
                                        tw[near], length, 10.0, 0.2, trace,
                                        handover=handover[near])
        got[length] = float(loss)
        driven = torch.stack(trace, dim=1).numpy()
        for row, p in enumerate(point[near].numpy()):
            h = first_off - p
            assert np.abs(driven[row, :h, 0] - r.speeds[p + 1: first_off + 1]).max() \
                < 2e-3 * KMH
            assert (driven[row, :h, 1] == r.gears[p: first_off]).all()
    assert got[30] == pytest.approx(got[45], rel=1e-6)
    # what the closed loop paid from each start to the handover, and the energy it handed over
    from ecogear.ecodrive.loss import window_cost
    one = torch.ones(1, 1)
    want = []
    for p in range(first_off - 25, first_off):
        v = r.speeds
        cost = w.terminal_ke * 0.5 * model.delta_m * (v[p] ** 2 - v[first_off] ** 2)
        cost /= w.scale_j
        for q in range(p, first_off):
            g_now = torch.nn.functional.one_hot(torch.tensor([[int(r.gears[q])]]),
                                                s.vehicle.num_gears).float()
            g_was = torch.nn.functional.one_hot(torch.tensor([int(gears[q])]),
                                                s.vehicle.num_gears).float()
            cost += float(window_cost(model, w, g_now, torch.tensor([[v[q], v[q + 1]]],
                                                                    dtype=torch.float32),
                                      rd.grade[q: q + 1, :1], rd.lo[q: q + 1, :1], one,
                                      torch.tensor([time_w]), g_was, torch.zeros(1)))
        want.append(cost)
    assert got[30] == pytest.approx(float(np.mean(want)), rel=1e-4)


@pytest.mark.slow
def test_the_kept_snapshot_is_the_best_scored_within_rounds_too(setup):
    """With rollout_score_every, snapshots within a round are scored as its end is, and
    the snapshot kept is the best of every score of either phase."""
    from ecogear.ecodrive.train import train

    s0, _, _ = setup
    s = _tiny(s0, rollout_epochs=6, rollout_steps=5, rollout_score_every=1,
              compile_loss=False)
    m = train(s, show_progress=False).metrics
    rollout_scores = m["rollout_scores"]
    assert [r["epoch"] for r in rollout_scores] == [1, 2, 3, 4, 5, 6]
    assert [r["epoch"] for r in m["sequence_rounds"]] == [3, 6]
    every = [(r["gap_pct"], "rollout", r["epoch"]) for r in rollout_scores]
    every += [(float(np.mean(r["gaps_pct"])), "window", r["epoch"]) for r in m["round_scores"]]
    best = min(every)
    assert (m["selected_score_pct"], m["selected_phase"], m["selected_epoch"]) == best
    assert len({r["gap_pct"] for r in rollout_scores}) == 6  # the network moved each epoch


@pytest.mark.slow
@pytest.mark.parametrize("hold_previous", [False, True])
def test_each_compiled_function_is_compiled_once_as_the_windows_grow(setup, monkeypatch,
                                                                     hold_previous):
    """The window set grows every round and the rollouts' first step has a speed without a
    gradient; neither may compile a graph again (dynamic=False compiles one per shape and
    grad mode, ~30 s each from a cold cache), with the plans read from the speed now or
    from their previous speed (the default). Counted by a backend that runs the traced
    graph as it is."""
    from collections import Counter

    from ecogear.ecodrive import train as train_mod

    graphs: Counter[str] = Counter()
    real_compile = torch.compile

    def counting(name):
        def backend(gm, example_inputs):
            graphs[name] += 1
            return gm.forward
        return backend

    monkeypatch.setattr(torch, "compile", lambda f, **kw: real_compile(
        f, backend=counting(f.__name__), **kw))
    monkeypatch.setattr(rollout, "_drive_compiled", torch.compile(rollout._drive,
                                                                  dynamic=False))
    monkeypatch.setattr(rollout, "_terminal_compiled", torch.compile(rollout._terminal,
                                                                     dynamic=False))
    s0, _, _ = setup
    s = _tiny(s0, batch_size=32, rollout_epochs=2, rollout_steps=3, rollout_batch=32,
              rollout_score_every=0, compile_loss=True, plan_hold_previous=hold_previous)
    m = train_mod.train(s, show_progress=False).metrics
    assert m["round_scores"][0]["windows"] < m["round_scores"][1]["windows"]
    assert graphs == {"_loss": 1, "_drive": 1, "_terminal": 1}


@pytest.mark.parametrize("asked", ["cheapest", "other"])
def test_the_driven_steps_gears_learn_the_best_gears_of_the_speeds_driven(setup, asked):
    """Holding 80 km/h on a flat road from its cheapest gear, the best gears of the speeds
    driven are that gear at every step, whichever gear the network asks for and drives: the
    term rollout_step_gear_weight adds is that weight times the cross-entropy of the first
    step's gear towards it."""
    s, _, _ = setup
    model, w = _model(s)
    d = np.arange(0.0, 4001.0, 250.0)
    route = Route("flat", d, np.full(len(d), 90.0 * KMH), np.zeros(len(d)), np.zeros(len(d)),
                  flying=True)
    mission = mission_from_route(route, s.cfg, s.vehicle.top_speed_mps)
    v0 = torch.full((3,), 80.0 * KMH)
    energy, pen, _, _ = model.costs(v0[:1], v0[:1], torch.zeros(1))
    best = int(torch.where(pen[0] > 0, torch.inf, energy[0]).argmin())
    g_count = s.vehicle.num_gears
    ask = best if asked == "cheapest" else (best + g_count - 1) % g_count
    net = GearNet(spec_for(s.cfg, g_count))
    with torch.no_grad():  # u = 0 holds the speed now; the gears' logits: `ask` by 2
        net.mlp[-1].weight.zero_()
        net.mlp[-1].bias.zero_()
        net.mlp[-1].bias[ask] = 2.0
    rd = rollout.roads(s, [mission])
    args = (net, model, w, rd, torch.tensor([0, 10, 20]), v0, torch.full((3,), best),
            torch.full((3,), 9.0e4), 5, 10.0, 0.2)
    with torch.no_grad():
        trace: list[torch.Tensor] = []
        plain = rollout.rollout_loss(*args, trace=trace)
        weighted = rollout.rollout_loss(*args, w_step_gear=7.0)
    driven = torch.stack(trace, dim=1)
    assert torch.allclose(driven[..., 0], v0[:, None])  # held
    assert bool((driven[..., 1] == ask).all())  # and driven in the asked gear
    logp = torch.log_softmax(10.0 * net.mlp[-1].bias[:g_count].detach(), dim=-1)[best]
    assert float(weighted - plain) == pytest.approx(-7.0 * float(logp), rel=1e-4)


@pytest.mark.slow
def test_the_rollouts_score_and_keep_the_average_of_the_weights(setup):
    """With rollout_ema_decay the network scored (and kept) is the weights' moving average:
    at a decay within float rounding of 1 it stays the rollouts' start, every score the
    same, while the weights trained move (the test above: a new score each epoch)."""
    from ecogear.ecodrive.train import train

    s0, _, _ = setup
    s = _tiny(s0, rollout_epochs=4, rollout_steps=5, rollout_score_every=1,
              compile_loss=False, rollout_ema_decay=1.0 - 1e-12)
    m = train(s, show_progress=False).metrics
    assert len({r["gap_pct"] for r in m["rollout_scores"]}) == 1
    start = min(float(np.mean(r["gaps_pct"])) for r in m["round_scores"])
    assert m["rollout_scores"][0]["gap_pct"] == pytest.approx(start, rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("per_start", [False, True])
def test_each_rollout_start_has_its_own_time_weight_when_asked(setup, monkeypatch, per_start):
    """With rollout_start_time_weights the rollouts' time weights are drawn per start within
    the training span (many a batch); without, each road's starts share the weight its closed
    loop drove at (at most a road a round: 2 roads, 2 rounds)."""
    from ecogear.ecodrive import train as training

    s0, _, _ = setup
    s = _tiny(s0, rollout_epochs=2, rollout_steps=5, compile_loss=False,
              rollout_start_time_weights=per_start)
    seen, real = [], rollout.rollout_loss

    def spy(net, model, w, r, point, v, gear, time_w, *args, **kwargs):
        seen.append(time_w.clone())
        return real(net, model, w, r, point, v, gear, time_w, *args, **kwargs)

    monkeypatch.setattr(training.rollouts, "rollout_loss", spy)
    training.train(s, show_progress=False)
    tw = torch.cat(seen)
    lo, hi = (f * s.time_weight for f in s.cfg.ecodrive.time_weight_span)
    assert len(seen) >= 2 and (tw >= lo * (1 - 1e-6)).all() and (tw <= hi * (1 + 1e-6)).all()
    distinct = len(set(tw.tolist()))
    assert distinct > len(tw) // 2 if per_start else distinct <= 4
