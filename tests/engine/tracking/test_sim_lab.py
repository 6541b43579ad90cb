"""The simulated OR's lab fixtures: the calibration phantom tracked and in the beam, the pivot
divot, the table cleared, the device's true T_C_Source, and the demo commands."""

import numpy as np
import pytest

from engine.calibration.synthetic import CALI_SPHERES_MM
from engine.geometry import RigidTransform, pose_distance, rotation_about
from engine.sim_control import SimControl
from engine.tracking.sim_lab import CALI_DIVOT_MM, calibration_phantom
from engine.tracking.sim_or import SimOR


def run(sim, clock, seconds, step=0.01):
    """The samples polled while the clock moves on ``seconds`` in steps."""
    return [s for _ in range(int(round(seconds / step))) for s in (clock.advance(step), sim.poll())[1]]


def test_the_phantom_is_tracked_only_while_placed_and_leaves_the_others_samples_alone(cfg, clock):
    def session(place):
        c = type(clock)(5.0)
        sim = SimOR(cfg, clock=c)
        sim.start()
        if place:
            sim.place_calibration_phantom()
        return sim, run(sim, c, 1.0)
    sim, with_phantom = session(True)
    _, without = session(False)
    cali = [s for s in with_phantom if s.marker == cfg.markers.calibration]
    others = [s for s in with_phantom if s.marker != cfg.markers.calibration]
    # ticks at 5.0 + k/60 delivered 20 ms later; the one at 5.0 was acquired before it was placed
    assert len(cali) == 58 and cali[0].t > 5.0 and not any(s.marker == cfg.markers.calibration for s in without)
    # its own random stream: the three markers' samples are bit-identical with or without it
    assert len(others) == len(without) and all(
        a.marker == b.marker and np.array_equal(a.T.matrix, b.T.matrix) for a, b in zip(others, without))
    true = sim.true_T_S_Cali()
    err = np.array([np.linalg.norm(s.T.t - true.t) for s in cali])
    assert 0.05 < np.sqrt(np.mean(err ** 2)) < 0.3              # the configured 0.15 mm RMS
    sim.remove_calibration_phantom()
    c0 = sim.clock()
    assert not any(s.marker == cfg.markers.calibration and s.t > c0 + 0.05 for s in run(sim, sim.clock, 0.5))


def test_the_station_puts_the_spheres_at_the_default_isocentre(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    T = sim.place_calibration_phantom()
    assert np.allclose(T @ np.mean(CALI_SPHERES_MM, axis=0), [0.0, 0.0, 1000.0])   # carm_kinematics' iso
    assert pose_distance(T, RigidTransform.identity())[1] == pytest.approx(10.0, abs=1e-6)
    assert calibration_phantom()["spheres_mm"] == [list(p) for p in CALI_SPHERES_MM]


def test_pivot_keeps_the_true_tip_in_the_divot_at_the_asked_tilt(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    with pytest.raises(ValueError, match="not placed"):
        sim.pivot_tool(10.0)
    T_cali = sim.place_calibration_phantom()
    divot = T_cali @ np.asarray(CALI_DIVOT_MM)
    for tilt, az, spin in ((0.0, 0.0, 0.0), (20.0, 45.0, 0.0), (25.0, 200.0, 70.0)):
        T = sim.pivot_tool(tilt, az, spin)
        assert np.allclose(T @ sim.tool_tip, divot)
        shaft = T.apply_vector(sim.tool_axis)
        assert np.degrees(np.arccos(-shaft[2])) == pytest.approx(tilt, abs=1e-9)   # from straight down
    # a spin turns the tool about its shaft: the relative rotation's axis is the shaft
    a, b = sim.pivot_tool(12.0, 30.0, -40.0), sim.pivot_tool(12.0, 30.0, 50.0)
    rel = b.R @ a.R.T
    shaft = a.apply_vector(sim.tool_axis)
    assert np.allclose(rel @ shaft, shaft) and np.allclose(rel, rotation_about(shaft, 90.0))


def test_the_table_cleared_hides_the_patient_from_shots_and_tracker(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    sim.start()
    sim.place_calibration_phantom()
    assert sim.instrument_scene().patient and len(sim.instrument_scene().balls) == 4
    t_out = clock()
    sim.set_patient_in_beam(False)
    out = run(sim, clock, 0.5)
    p = [s for s in out if s.marker == cfg.markers.patient and s.t > t_out]
    assert p and not any(s.valid for s in p)
    scene = sim.instrument_scene()
    assert not scene.patient
    want = sim.T_S_Pre().inverse() @ (sim.true_T_S_Cali() @ np.asarray(CALI_SPHERES_MM))
    assert np.allclose([b.centre for b in scene.balls], want) and {b.material for b in scene.balls} == {"aluminium"}
    sim.set_patient_in_beam(True)
    assert any(s.valid for s in run(sim, clock, 0.5) if s.marker == cfg.markers.patient)


def test_true_T_C_Source_is_where_the_xrays_come_from(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    sim.set_carm(orbital=20.0, angular=-10.0)
    T_S_C = sim.believed_T_S_Source() @ sim.T_C_Source.inverse()          # the gantry marker
    assert pose_distance(T_S_C @ sim.true_T_C_Source(), sim.true_T_S_Source())[0] < 1e-9
    assert pose_distance(sim.true_T_C_Source(), sim.T_C_Source)[0] > 0.5  # the nominal is 1.7 mm off


def test_sim_control_runs_the_lab(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    ctl = SimControl(sim)
    assert not ctl.pivot_cannula(10.0).ok and "place the calibration phantom" in ctl.pivot_cannula(10.0).message
    assert ctl.place_calibration_phantom().ok and not sim.patient_in_beam
    assert ctl.pivot_cannula(15.0, 90.0).ok
    before = sim.T_S_T()
    assert ctl.spin_cannula(60.0).ok
    after = sim.T_S_T()
    shaft = before.apply_vector(sim.tool_axis)
    assert np.allclose(after.apply_vector(sim.tool_axis), shaft) and np.allclose(after @ sim.tool_tip, sim.divot_S())
    assert ctl.place_calibration_phantom(False).ok and sim.patient_in_beam and sim.true_T_S_Cali() is None


def test_the_truth_survives_a_calibrated_config(cfg, clock):
    """A stack rebuilt on a calibrated config keeps the OR's world when given its truth: the
    calibrated belief is then exact; without it the world would move with the belief."""
    import dataclasses

    a = SimOR(cfg, clock=clock, T_P_Pre_true=RigidTransform.from_translation([1.0, 2.0, 3.0]))
    cal = dataclasses.replace(cfg, carm=dataclasses.replace(cfg.carm, T_C_Source=a.true_T_C_Source()),
                              tool=dataclasses.replace(cfg.tool, tip_mm=(0.0, 0.0, 251.0)))
    b = SimOR(cal, clock=clock, **a.truth())
    assert pose_distance(b.true_T_C_Source(), a.true_T_C_Source())[0] < 1e-9
    assert pose_distance(b.calibration_error, RigidTransform.identity())[0] < 1e-9
    assert np.allclose(b.tool_tip, a.tool_tip) and np.allclose(b.T_P_Pre_true.t, [1.0, 2.0, 3.0])
    assert pose_distance(SimOR(cal, clock=clock).true_T_C_Source(), a.true_T_C_Source())[0] > 0.5
