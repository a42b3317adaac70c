"""Force log, synchronisation with frames, stress, strain and the jamming point."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import (
    frame_forces,
    global_strain,
    jamming_point,
    read_force_log,
    stress,
    windows_before_frames,
    windows_end_of_steps,
)


def synthetic_log(rng, n_steps=6, *, move=15.0, relax=60.0, scan=40.0, rate=100.0):
    """Stepwise loading: the force ramps while the piston moves, overshoots and relaxes to a plateau."""
    plateaus = 20.0 * np.arange(1, n_steps + 1) ** 1.5  # N, total of the two sensors
    step = move + relax + scan
    t = np.arange(0.0, n_steps * step, 1.0 / rate)
    f = np.zeros_like(t)
    starts = step * np.arange(n_steps)
    for k, t0 in enumerate(starts):
        prev = plateaus[k - 1] if k else 0.0
        in_move = (t >= t0) & (t < t0 + move)
        f[in_move] = prev + (1.3 * plateaus[k] - prev) * (t[in_move] - t0) / move
        after = (t >= t0 + move) & (t < t0 + step)
        f[after] = plateaus[k] + 0.3 * plateaus[k] * np.exp(-(t[after] - t0 - move) / 4.0)
    f = f + rng.normal(0.0, 0.2, t.size)
    frames = starts + move + relax  # scans start after the relaxation
    return t, f, plateaus, np.append(starts, n_steps * step), frames


def write_csv(path, t, f, *, sep=",", decimal=".", header=True):
    share = 0.45  # sensor 0 carries 45 % of the load
    lines = [sep.join(["time_s", "left_N", "right_N"])] if header else []
    for ti, fi in zip(t, f, strict=True):
        cells = [f"{ti:.3f}", f"{share * fi:.4f}", f"{(1 - share) * fi:.4f}"]
        lines.append(sep.join(c.replace(".", decimal) for c in cells))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("sep", "decimal", "header"), [(",", ".", True), (";", ",", True), ("\t", ".", False)]
)
def test_read_force_log_and_synchronise_with_frames(tmp_path, sep, decimal, header):
    rng = np.random.default_rng(7)
    t, f, plateaus, step_starts, frames = synthetic_log(rng)
    path = tmp_path / "force.csv"
    write_csv(path, t, f, sep=sep, decimal=decimal, header=header)
    log = read_force_log(path)
    assert log.forces.shape == (t.size, 2)
    assert log.names == (("left_N", "right_N") if header else ("sensor0", "sensor1"))
    np.testing.assert_allclose(log.time, t, atol=1e-3)
    np.testing.assert_allclose(log.total, f, atol=2e-4)

    # 30 s before each scan: the relaxed part of the step (transient decayed to 0.3 e^-7.5 = 2e-4 of it)
    ff = frame_forces(log, windows_before_frames(frames, duration=30.0))
    np.testing.assert_allclose(ff.mean, plateaus, rtol=2e-3, atol=0.05)
    np.testing.assert_array_equal(ff.n_samples, 3001)
    np.testing.assert_allclose(ff.per_sensor[:, 0] / ff.mean, 0.45, rtol=1e-3)
    # the same windows from the step boundaries: the last 30 s of each step hold the scan, also relaxed
    fs = frame_forces(log, windows_end_of_steps(step_starts, duration=30.0))
    np.testing.assert_allclose(fs.mean, plateaus, rtol=2e-3, atol=0.05)
    # a window during the piston motion does not give the relaxed force
    moving = frame_forces(log, np.array([[116.0, 126.0]]))
    assert abs(moving.mean[0] - plateaus[1]) > 5.0


def test_force_log_rows_with_missing_values_are_dropped(tmp_path):
    path = tmp_path / "f.csv"
    path.write_text("t,f\n0.00,1.0\n0.01,\n0.02,3.0\nx,4\n0.03,5.0\n")
    log = read_force_log(path, time_scale=1e3)  # time_scale multiplies the stored times (here ks -> s)
    np.testing.assert_allclose(log.time, [0.0, 20.0, 30.0])
    np.testing.assert_allclose(log.total, [1.0, 3.0, 5.0])
    empty = frame_forces(log, np.array([[100.0, 200.0]]))
    assert np.isnan(empty.mean[0]) and empty.n_samples[0] == 0
    with pytest.raises(ValueError):
        windows_end_of_steps(np.array([0.0, 10.0]), duration=20.0)


def test_stress_and_global_strain_by_hand():
    # 100 N on a 202 mm piston and 15 mm high grains: 100 / (0.202 m * 0.015 m) = 33003.30033 Pa
    assert stress(100.0, 202.0) == pytest.approx(33003.30033, rel=1e-9)
    np.testing.assert_allclose(
        stress(np.array([0.0, 50.0]), 270.0, grain_height_mm=10.0), [0.0, 18518.518518518518]
    )
    # 270 mm long box compressed by 0.5 mm steps
    L = 270.0 - 0.5 * np.arange(4)
    np.testing.assert_allclose(global_strain(L), [0.0, 0.5 / 270, 1.0 / 270, 1.5 / 270])
    np.testing.assert_allclose(global_strain(L, initial_length=300.0)[0], 0.1)


def test_jamming_point_is_the_first_frame_above_threshold():
    phi = np.array([0.78, 0.79, 0.80, 0.81, 0.82])
    P = np.array([10.0, np.nan, 900.0, 1500.0, 900.0])
    Z = np.array([2.0, 2.5, 3.0, 3.8, 4.0])
    j = jamming_point(phi, P, Z)
    assert (j.index, j.phi_J, j.Z_J, j.P_J) == (3, 0.81, 3.8, 1500.0)
    assert jamming_point(phi, P, threshold=500.0).index == 2
    assert np.isnan(jamming_point(phi, P).Z_J)
    with pytest.raises(ValueError, match="never jams"):
        jamming_point(phi, P, threshold=1e4)
