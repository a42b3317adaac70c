"""The mechanical compaction experiment (synthetic.compaction): spec validation, elements, contact, solver
against closed forms, the experiment's physics and its rendering against the exact map."""

from __future__ import annotations

import numpy as np
import pytest

import metrics
from synthetic.compaction import ExperimentSpec, simulate
from synthetic.compaction.material import element_energy, element_forces_tangent, scatter_vector
from synthetic.compaction.mesh import disk_mesh
from synthetic.compaction.solver import Packing, System
from synthetic.compaction.truth import force_log

E0 = 0.45
MU = E0 / 3.0


# ------------------------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("field", "value", "word"),
    [
        ("kappa", 1.5, "kappa"),
        ("kappa", -0.1, "kappa"),
        ("n_steps", 0, "n_steps"),
        ("n_particles", 400, "n_particles"),
        ("n_particles", 0, "n_particles"),
        ("piston_wall", "left", "piston_wall"),
        ("box_mm", (100.0, -1.0), "box_mm"),
        ("mesh_size_mm", 0.1, "mesh_size_mm"),
    ],
)
def test_bad_specs_raise_before_any_work(field, value, word):
    with pytest.raises(ValueError, match=word):
        ExperimentSpec(**{field: value})


def test_simulate_refuses_a_non_spec():
    with pytest.raises(TypeError, match="ExperimentSpec"):
        simulate({"kappa": 0.5})


# ------------------------------------------------------------------------------------------------ mesh
def test_disk_mesh_is_a_valid_ccw_triangulation_of_its_boundary_polygon():
    m = disk_mesh(10.0, boundary_spacing=0.5, mesh_size=2.0)
    assert np.all(m.areas > 0)
    b = m.nodes[: m.n_boundary]
    assert metrics.polygon_area(b) == pytest.approx(m.area, rel=1e-12)  # the mesh covers the polygon
    assert np.allclose(np.hypot(*b.T), 10.0)
    M = m.n_boundary
    assert m.area == pytest.approx(0.5 * M * 100 * np.sin(2 * np.pi / M), rel=1e-12)  # inscribed M-gon


# -------------------------------------------------------------------------------------------- material
def test_element_forces_and_tangent_are_the_derivatives_of_the_energy(rng):
    m = disk_mesh(5.0, boundary_spacing=1.0, mesh_size=2.0)
    g, A = m.shape_gradients(), m.areas
    x = m.nodes @ np.array([[1.04, 0.08], [-0.05, 0.95]]).T + rng.normal(0, 0.03, m.nodes.shape)
    E, f, K = element_forces_tangent(x, m.elements, g, A, MU, False)
    F = np.zeros(x.size)
    scatter_vector(f, m.elements, F)
    h = 1e-6
    for i in rng.choice(x.size, 12, replace=False):
        xp, xm = x.ravel().copy(), x.ravel().copy()
        xp[i] += h
        xm[i] -= h
        num = (element_energy(xp.reshape(-1, 2), m.elements, g, A, MU)
               - element_energy(xm.reshape(-1, 2), m.elements, g, A, MU)) / (2 * h)
        assert num == pytest.approx(F[i], abs=1e-8)
    e = 7
    tri, ge, Ae = m.elements[e : e + 1], g[e : e + 1], A[e : e + 1]
    num = np.zeros((6, 6))
    for c in range(6):
        a, i = divmod(c, 2)
        xp, xm = x.copy(), x.copy()
        xp[tri[0, a], i] += h
        xm[tri[0, a], i] -= h
        num[:, c] = (element_forces_tangent(xp, tri, ge, Ae, MU, False)[1][0].ravel()
                     - element_forces_tangent(xm, tri, ge, Ae, MU, False)[1][0].ravel()) / (2 * h)
    assert np.allclose(num, K[e], atol=1e-7)
    # the projected tangent is positive semi-definite and differs from the exact one only in compression
    Kp = element_forces_tangent(x, m.elements, g, A, MU, True)[2]
    assert np.min(np.linalg.eigvalsh(Kp)) > -1e-12


def test_small_strain_limit_is_plane_stress_hooke_with_E0_and_nu_half():
    # uniaxial in-plane stress sigma_xx = s: eps_xx = s / E, eps_yy = -nu s / E with nu = 1/2
    from synthetic.compaction.material import element_stress

    m = disk_mesh(3.0, boundary_spacing=1.0, mesh_size=1.5)
    eps = 1e-5
    x = m.nodes * np.array([1 + eps, 1 - 0.5 * eps])
    _, sig = element_stress(x, m.elements, m.shape_gradients(), MU)
    assert sig[:, 0, 0] == pytest.approx(E0 * eps, rel=1e-4)
    assert np.abs(sig[:, 1, 1]).max() < 1e-4 * E0 * eps * 10


# ----------------------------------------------------------------------------------- contact, solver
def _disk_between_plates(delta, *, hb=0.1):
    R = 10.0
    pk = Packing(kinds=("soft",), centers=np.array([[50.0, R]]), radii=np.array([R]))
    m = disk_mesh(R, boundary_spacing=hb, mesh_size=1.0, grading=0.1)
    spec = ExperimentSpec()  # the experiment's contact stiffness
    s = System(pk, {0: m}, mu=MU, penalty=spec.penalty_N_mm3, point_penalty=spec.point_penalty_N_mm2, height=15.0)
    walls = np.array([0.0, 100.0, delta / 2, 2 * R - delta / 2])
    pos, st = s.solve(s.X0.copy(), walls, piston=3, tolerance=1e-6, force_floor=1e-3, max_iterations=100)
    return s, pos, walls, st, R, m


def test_hertz_contact_width_and_diametral_compression_centre_stress():
    """A soft disk squeezed between two rigid plates at small load: the half-width of each contact follows
    2-D Hertz, b = sqrt(4 f R / (pi E*)) with E* = E0 (plane stress, rigid plate), and the centre's stress
    that of the diametral compression of a disk, sigma_xx = 2 f / (pi D), sigma_yy = -6 f / (pi D)."""
    from synthetic.compaction.material import element_stress

    s, pos, walls, st, R, m = _disk_between_plates(0.2)
    assert st.converged
    c = s.contacts(pos, walls)
    f = s.wall_forces(c)[3] / s.height  # N per mm of thickness
    assert s.wall_forces(c)[2] == pytest.approx(s.wall_forces(c)[3], rel=1e-4)  # balance
    act = (c.kind == 2) & (c.master == 3) & (c.gap < s.eps)  # nodes carrying force
    x = pos[c.pts[act, 0], 0]
    b = 0.5 * (x.max() - x.min()) + 0.5 * 0.1  # active nodes' extent plus half a node spacing
    b_hertz = np.sqrt(4 * f * R / (np.pi * E0))
    assert b == pytest.approx(b_hertz, rel=0.06)
    # the truth's contact length (synthetic.compaction.truth.resolved_length): 11 loaded nodes, Hertz's width
    from synthetic.compaction.truth import contact_report

    rep = contact_report(s, pos, walls, min_force=0.0, E_rigid=1200.0)
    (l_top,) = rep["wall_length_mm"][rep["wall_index"] == 3]
    assert l_top == pytest.approx(2 * b_hertz, rel=0.02)
    _, sig = element_stress(pos, m.elements, m.shape_gradients(), MU)
    cen = pos[m.elements].mean(axis=1)
    near = np.hypot(cen[:, 0] - 50.0, cen[:, 1] - R) < 1.5
    D = 2 * R
    assert sig[near, 0, 0].mean() == pytest.approx(2 * f / (np.pi * D), rel=0.1)
    assert sig[near, 1, 1].mean() == pytest.approx(-6 * f / (np.pi * D), rel=0.1)


@pytest.mark.parametrize("delta", [0.02, 0.1, 0.4])
def test_truth_contact_length_is_hertz_width_at_the_experiment_boundary_spacing(delta):
    """A disk between plates meshed as the experiment's grains (0.5 mm between boundary nodes): its contact
    lengths are 2-D Hertz's within 5 % from 0.2 to 2.3 mm, where the loaded nodes alone (the old rule: half
    an edge past each) said 1.0 mm at the two lightest loads."""
    from synthetic.compaction.truth import RESOLVED_NODES, active_length, contact_report

    s, pos, walls, st, R, m = _disk_between_plates(delta, hb=0.5)
    assert st.converged
    rep = contact_report(s, pos, walls, min_force=0.0, E_rigid=1200.0)
    c = s.contacts(pos, walls)
    for w in (2, 3):
        f = s.wall_forces(c)[w] / s.height
        l_hertz = 2 * np.sqrt(4 * f * R / (np.pi * E0))
        (length,) = rep["wall_length_mm"][rep["wall_index"] == w]
        assert length == pytest.approx(l_hertz, rel=0.05)
        loaded = np.zeros(m.n_boundary, dtype=bool)
        loaded[c.node[(c.master == w) & (c.gap < c.eps)]] = True
        if loaded.sum() < RESOLVED_NODES:  # the old rule, on the same nodes
            assert active_length(pos[: m.n_boundary], loaded) > 1.3 * l_hertz


def test_truth_soft_soft_contact_length_is_hertz_width_with_half_the_modulus():
    """Two equal soft disks stacked between plates, finely meshed (0.1 mm): the pair's length, from its
    loaded nodes (`resolved_length`), is the 2-D Hertz width with R* = R / 2 and E* = E0 / 2 (plane stress),
    as the truth takes it for a contact its nodes do not resolve; each plate's, with R and E0."""
    from synthetic.compaction.truth import contact_report

    R, delta = 10.0, 0.4
    pk = Packing(kinds=("soft", "soft"), centers=np.array([[50.0, R], [50.0, 3 * R]]), radii=np.array([R, R]))
    m = disk_mesh(R, boundary_spacing=0.1, mesh_size=1.0, grading=0.1)
    spec = ExperimentSpec()
    s = System(pk, {0: m, 1: m}, mu=MU, penalty=spec.penalty_N_mm3, point_penalty=spec.point_penalty_N_mm2,
               height=15.0)
    walls = np.array([50 - R - 0.3, 50 + R + 0.3, delta / 2, 4 * R - delta / 2])  # side walls: no sliding off
    pos, st = s.solve(s.X0.copy(), walls, piston=3, tolerance=1e-6, force_floor=1e-3, max_iterations=200)
    assert st.converged
    rep = contact_report(s, pos, walls, min_force=0.0, E_rigid=1200.0)
    f = rep["pair_force_N"][0] / s.height
    assert rep["pair_length_mm"][0] == pytest.approx(2 * np.sqrt(4 * f * (R / 2) / (np.pi * E0 / 2)), rel=0.02)
    for w in (2, 3):
        (length,) = rep["wall_length_mm"][rep["wall_index"] == w]
        assert length == pytest.approx(2 * np.sqrt(4 * f * R / (np.pi * E0)), rel=0.03)


# ------------------------------------------------------------------------------------ a small experiment
# a row of four grains (two soft, two rigid) in a box one large grain high: a packing whose every step
# converges to the solver tolerance in tens of iterations (random 2-D packings are in bench/)
ROW = dict(kappa=0.5, n_particles=4, box_mm=(150.0, 31.0), n_steps=7, steps_before_contact=2, seed=2,
           boundary_spacing_mm=0.6, mesh_size_mm=2.5, max_iterations=150)


@pytest.fixture(scope="module")
def row(tmp_path_factory):
    cache = tmp_path_factory.mktemp("compaction-cache")
    return simulate(ExperimentSpec(**ROW), cache_dir=cache), cache


def test_row_experiment_converges_and_its_physics_holds(row):
    exp, _ = row
    assert all(s.converged for s in exp.solver), [(s.iterations, s.residual_N) for s in exp.solver]
    s = exp.summary()
    P = s["P"]
    assert P[0] == 0.0 and P[1] == 0.0  # before contact
    jam = metrics.jamming_point(s["phi"], P, s["Z"], threshold=1e3)
    assert np.all(np.diff(s["phi"][jam.index :]) > 0)  # phi rises with the piston after jamming
    assert np.all(np.diff(P[jam.index :]) > 0)  # and so does P
    for k in range(exp.n_frames):
        w = exp.wall_forces_N[k]
        # every grain is in balance to the tolerance (a soft grain's net force, not only each node's), so the
        # force balance on the box closes to the grains' residual forces
        g = exp.system.gradient(exp.positions_mm[k], exp.walls_mm[k])[1]
        assert exp.system.residual_N(g) <= exp.solver[k].tolerance_N
        assert abs(w[0] - w[1]) <= exp.n_particles * exp.solver[k].tolerance_N
        # a third of a 2400 dpi pixel (10.6 um) at most: the penetration is the contact pressure over the
        # penalty (ExperimentSpec.penalty_N_mm3), up to 2.1 um here
        assert exp.solver[k].max_penetration_mm < 10.6e-3 / 3
    k = exp.n_steps
    for g in range(exp.n_particles):
        C = np.einsum("eji,ejk->eik", exp.deformation_gradient(g, k), exp.deformation_gradient(g, k))
        if exp.kinds[g] == "rigid":
            assert np.abs(C - np.eye(2)).max() < 1e-6
    assert s["vm_mean_soft"][-1] < 1.0
    assert s["asphericity_soft"][-1] > s["asphericity_soft"][jam.index]


def test_soft_grain_area_follows_the_plane_stress_incompressible_law(row):
    """Relative area change of each loaded soft grain against tr(sigma_mean) / (2 E0), sigma_mean the mean
    Cauchy stress from the grain's contact forces (Love-Weber: sum of x (x) f over the grain's nodes): the
    small-strain law of plane-stress incompressible neo-Hookean (nu = 1/2), to within 15 % plus 1e-4."""
    exp, _ = row
    k = exp.n_steps
    s = exp.system
    for grain in range(exp.n_particles):
        if exp.kinds[grain] != "soft":
            continue
        loc = s.local[grain]
        a, b = s.node_start[loc], s.node_start[loc + 1]
        x = exp.positions_mm[k, a:b]
        # at equilibrium the contact force on each node, -dE_contact/dx, equals dE_elastic/dx
        el = s._assemble_parts(exp.positions_mm[k], exp.walls_mm[k], tangent=False)[4].reshape(-1, 2)[a:b]
        f_contact = el  # N/mm, per unit thickness
        area = metrics.polygon_area(exp.boundary_mm(grain, k))
        sigma = np.einsum("ni,nj->ij", x - x.mean(axis=0), f_contact) / area
        d_area = area / exp.meshes[grain].area - 1.0
        assert d_area < 0
        assert d_area == pytest.approx(np.trace(sigma) / (2 * E0), rel=0.15, abs=1e-4)


def test_simulation_is_cached_and_reproducible(row):
    exp, cache = row
    again = simulate(ExperimentSpec(**ROW), cache_dir=cache)  # loaded from the cache
    assert np.array_equal(again.positions_mm, exp.positions_mm)
    assert again.observables(exp.n_steps) == exp.observables(exp.n_steps)
    fresh = simulate(ExperimentSpec(**{**ROW, "n_steps": 3}))  # recomputed: the same first steps
    assert np.allclose(fresh.positions_mm, exp.positions_mm[:4], atol=1e-9)


def test_a_cached_experiment_with_older_contact_reports_has_them_recomputed(row, tmp_path):
    from synthetic.compaction.truth import REPORT_VERSION

    exp, cache = row
    (path,) = cache.glob("compaction-*.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    assert int(arrays["report_version"]) == REPORT_VERSION
    del arrays["report_version"]  # a file of version 1
    arrays["c_pair_length_mm"] = arrays["c_pair_length_mm"] + 1.0
    old = tmp_path / path.name
    np.savez_compressed(old, **arrays)
    again = simulate(ExperimentSpec(**ROW), cache_dir=tmp_path)
    k = exp.n_steps
    assert again.contacts_raw[k]["pair_length_mm"] == pytest.approx(exp.contacts_raw[k]["pair_length_mm"], rel=1e-12)
    assert again.observables(k) == exp.observables(k)
    with np.load(old) as z:  # written again with this version
        assert int(z["report_version"]) == REPORT_VERSION


def test_exact_fields_and_boundary(row):
    exp, _ = row
    layout = exp.layout(px_per_mm=4.0)
    k = exp.n_steps
    soft = exp.kinds.index("soft")
    nb = exp.meshes[soft].n_boundary
    X = layout.to_px(exp.reference_nodes_mm(soft))[nb:]  # interior nodes (boundary ones may fall outside)
    u = exp.displacement_px(soft, X, k, layout)
    assert np.allclose(X + u, layout.to_px(exp.nodes_mm(soft, k))[nb:], atol=1e-9)  # nodes map to nodes
    G = exp.gradient(soft, X[:50], k, layout)
    assert G.shape == (50, 2, 2) and np.all(np.isfinite(G))
    assert np.isnan(exp.displacement_px(soft, np.array([[-100.0, -100.0]]), k, layout)).all()
    b = exp.boundary_px(soft, k, layout)
    assert metrics.polygon_area(b) == pytest.approx(exp.grain_table(k)["area_mm2"][soft] * 16, rel=1e-12)
    ms = exp.metrics_settings(layout)
    box = metrics.Box(*ms["box"]).with_piston(ms["box"][1] - k * ms["piston_step"])
    assert box.area == pytest.approx(16 * np.prod(np.diff(np.reshape(exp.box_mm(k), (2, 2)), axis=1)), rel=1e-12)


# ------------------------------------------------------------------------------------------- rendering
def test_rendered_pixels_are_the_speckle_at_the_inverse_mapped_point(row):
    from synthetic.compaction.render import RenderStyle, grain_speckle

    exp, _ = row
    layout = exp.layout(px_per_mm=4.0)
    k = exp.n_steps
    style = RenderStyle(noise=0.0)
    img = exp.render(k, layout, bits=None, quadrature=1, style=style)
    soft = exp.kinds.index("soft")
    # pixel centres well inside the deformed grain: their reference points by an independent inverse map
    import matplotlib.tri as mtri

    nodes = layout.to_px(exp.nodes_mm(soft, k))
    ref = layout.to_px(exp.reference_nodes_mm(soft))
    tri = mtri.Triangulation(nodes[:, 0], nodes[:, 1], exp.elements(soft))
    cx, cy = nodes[: exp.meshes[soft].n_boundary].mean(axis=0)
    jj, ii = np.meshgrid(np.arange(int(cx) - 15, int(cx) + 15), np.arange(int(cy) - 15, int(cy) + 15))
    px = np.column_stack([jj.ravel(), ii.ravel()]).astype(float)
    e = tri.get_trifinder()(px[:, 0], px[:, 1])
    assert np.all(e >= 0)
    t = exp.elements(soft)[e]
    a, b, c = nodes[t[:, 0]], nodes[t[:, 1]], nodes[t[:, 2]]
    M = np.stack([b - a, c - a], axis=2)
    lam = np.linalg.solve(M, (px - a)[..., None])[..., 0]
    X = ref[t[:, 0]] + lam[:, :1] * (ref[t[:, 1]] - ref[t[:, 0]]) + lam[:, 1:] * (ref[t[:, 2]] - ref[t[:, 0]])
    sp = grain_speckle(exp, soft, layout, style)
    expect = sp.intensity(X[:, 0], X[:, 1])
    assert np.allclose(img[ii.ravel(), jj.ravel()], expect, atol=1e-9)


@pytest.mark.parametrize("quadrature", [1, 2, 3])
def test_renderer_gives_the_pixels_of_the_numpy_reference_with_any_thread_count(row, quadrature):
    """The numba band renderer (rows in parallel, speckle evaluated in the kernel) against the numpy one it
    replaced (`tests.naive.compaction_band`): the same bits, with 1 thread or all of them."""
    import numba

    from synthetic.compaction.render import RenderStyle, frame_bands
    from tests.naive import compaction_band

    exp, _ = row
    layout = exp.layout(px_per_mm=3.0)
    style = RenderStyle(noise=0.0)
    k = exp.n_steps
    bands = list(frame_bands(exp, k, layout, style=style, quadrature=quadrature, band_rows=64, noise=False))
    assert sum(len(b) for _, b in bands) == layout.shape[0]
    for r0, band in bands:
        assert np.array_equal(band, compaction_band(exp, k, layout, style, r0, r0 + len(band), quadrature))
    n = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = np.vstack([b for _, b in frame_bands(exp, k, layout, style=style, quadrature=quadrature,
                                                    band_rows=64, noise=False)])
    finally:
        numba.set_num_threads(n)
    assert np.array_equal(one, np.vstack([b for _, b in bands]))
    # a range of rows (noise included) is those rows of the whole frame
    whole = np.vstack([b for _, b in frame_bands(exp, k, layout, quadrature=quadrature, band_rows=64)])
    part = np.vstack([b for _, b in frame_bands(exp, k, layout, quadrature=quadrature, band_rows=64,
                                                rows=(64, 100))])
    assert np.array_equal(part, whole[64:100])
    with pytest.raises(ValueError, match="rows"):
        next(frame_bands(exp, k, layout, band_rows=64, rows=(10, 100)))


def test_pixel_coverage_of_a_grain_equals_its_exact_area(row):
    from synthetic.compaction.render import RenderStyle
    from synthetic.scene import SpeckleStyle

    exp, _ = row
    layout = exp.layout(px_per_mm=4.0)
    k = exp.n_steps
    flat = SpeckleStyle(background=100.0, density=1e-9)
    style = RenderStyle(soft=flat, rigid=SpeckleStyle(background=100.0 - 1e-9, density=1e-9), background=0.0,
                        noise=0.0)
    img = exp.render(k, layout, bits=None, quadrature=4, style=style)
    area = sum(metrics.polygon_area(exp.boundary_px(g, k, layout)) for g in range(exp.n_particles))
    perim = sum(metrics.polygon_perimeter(exp.boundary_px(g, k, layout)) for g in range(exp.n_particles))
    covered = img.sum() / 100.0
    assert abs(covered - area) < 0.02 * perim  # a fraction of a pixel per pixel of boundary


def test_frames_are_written_whole_or_tiled_and_agree(row, tmp_path):
    import tifffile

    from synthetic.compaction.render import write_frame

    exp, _ = row
    layout = exp.layout(px_per_mm=2.0)
    paths = exp.write_frames(tmp_path / "frames", layout, steps=[0, exp.n_steps])
    assert [p.name for p in paths] == ["frame_000.tif", f"frame_{exp.n_steps:03d}.tif"]
    whole = tifffile.imread(paths[1])
    assert whole.dtype == np.uint8 and whole.shape == layout.shape
    tiled = write_frame(exp, exp.n_steps, tmp_path / "tiled.tif", layout, tiled=True, tile=64)
    assert np.array_equal(tifffile.imread(tiled), whole)
    soft_px = whole[whole > 150].size
    rigid_px = whole[(whole > 100) & (whole < 150)].size
    assert soft_px > 0 and rigid_px > 0  # two grey classes for the segmentation


# ---------------------------------------------------------------------------------- truth.h5, force log
def test_truth_file_has_the_run_summary_names_with_units(row, tmp_path):
    import h5py

    from pipeline.report import SUMMARY_COLUMNS

    exp, _ = row
    layout = exp.layout(px_per_mm=4.0)
    path = exp.write_truth(tmp_path / "truth.h5", layout)
    with h5py.File(path, "r") as f:
        names = {c for c, _, _ in SUMMARY_COLUMNS} - {"seconds"}
        assert names <= set(f["summary"])
        for name in f["summary"]:
            ds = f["summary"][name]
            assert {"units", "description"} <= set(ds.attrs)
            assert len(ds) == exp.n_frames
        assert f.attrs["px_per_mm"] == 4.0
        k = f"{exp.n_steps:05d}"
        assert f["frames"][k]["contacts"]["pairs"].shape[1] == 2
        assert np.allclose(f["summary"]["phi"][()], exp.summary()["phi"])
        for g in f["frames"][k]["grains"]:
            for ds in f["frames"][k]["grains"][g].values():
                assert {"units", "description"} <= set(ds.attrs)


def test_an_unconverged_step_is_solved_again_in_smaller_piston_increments(row):
    """Newton capped at 10 iterations (fewer than some of the row's loaded steps take): those are solved again in
    half and quarter increments of the piston and converge to the uncapped run's state; without sub-steps
    (depth 0) they stay flagged unconverged."""
    exp, _ = row
    capped = simulate(ExperimentSpec(**{**ROW, "n_steps": 4, "max_iterations": 10}))
    assert all(s.converged for s in capped.solver), [(s.iterations, s.substeps) for s in capped.solver]
    slow = [s.iterations > 10 for s in exp.solver[:5]]  # the steps the cap stops
    assert any(slow) and [s.substeps > 1 for s in capped.solver] == slow
    assert capped.summary()["P"][3:] == pytest.approx(exp.summary()["P"][3:5], rel=0.03)
    k = slow.index(True)
    flat = simulate(ExperimentSpec(**{**ROW, "n_steps": k, "max_iterations": 10, "max_substep_depth": 0}))
    assert not flat.solver[k].converged and flat.solver[k].substeps == 1


def test_force_log_averages_to_the_simulated_forces(row, tmp_path):
    exp, _ = row
    path = tmp_path / "force.csv"
    times = exp.write_force_log(path, noise_N=0.01)
    log = metrics.read_force_log(path)
    assert log.names == ("sensor1_N", "sensor2_N")
    assert np.median(np.diff(log.time)) == pytest.approx(0.01)
    ff = metrics.frame_forces(log, metrics.windows_before_frames(times, duration=30.0))
    F = np.array([exp.piston_force_N(k) for k in range(exp.n_frames)])
    assert np.allclose(ff.mean, F, atol=5e-3, rtol=1e-3)
    # every other step scanned: the same log, a frame time at those steps only
    t, sensors, frames = force_log(exp, noise_N=0.01, steps=range(0, exp.n_frames, 2))
    assert np.allclose(t, log.time, atol=1e-4) and np.allclose(sensors, log.forces, atol=1e-4)
    assert np.array_equal(frames, times[::2])
    with pytest.raises(ValueError, match="steps"):
        force_log(exp, steps=[2, 1])


def test_halving_the_mesh_changes_the_grain_averaged_von_mises_measure_by_less_than_1e_3():
    vm = []
    for hb, hi in ((0.8, 3.0), (0.4, 1.5)):
        e = simulate(ExperimentSpec(**{**ROW, "boundary_spacing_mm": hb, "mesh_size_mm": hi}))
        assert all(s.converged for s in e.solver)
        soft = [g for g in range(e.n_particles) if e.kinds[g] == "soft"]
        vm.append(e.grain_table(e.n_steps)["vm_mean"][soft].mean())
    assert vm[0] < 1.0 and vm[1] < 1.0
    assert abs(vm[0] - vm[1]) < 1e-3


def test_a_rigid_packing_ends_at_the_pressure_limit():
    """kappa = 0 past jamming: only the point penalty deforms, so the experiment ends at the last step with
    P <= max_pressure_Pa, every kept step converged and the disks' overlaps far below a 2400 dpi pixel."""
    spec = ExperimentSpec(kappa=0.0, n_particles=12, box_mm=(110.0, 80.0), n_steps=10, seed=0)
    exp = simulate(spec)
    assert 1 <= exp.n_steps < spec.n_steps
    assert exp.positions_mm.shape[0] == exp.n_frames == len(exp.solver) == len(exp.contacts_raw)
    P = exp.summary()["P"]
    assert P.max() <= spec.max_pressure_Pa
    assert all(s.converged for s in exp.solver)
    assert max(s.max_penetration_mm for s in exp.solver) < 1e-3
    with pytest.raises(ValueError, match="max_pressure_Pa"):
        ExperimentSpec(max_pressure_Pa=0.0)


@pytest.mark.parametrize("kappa", [0.5, 1.0])
def test_a_random_packing_converges_in_every_step(kappa):
    """12 random grains squeezed 3.5 mm past jamming (the loaded steps a first solver left unconverged):
    every step converges to the tolerance, phi rises with the piston, P rises from 0 once the grains jam,
    and the penetration stays below a third of a 2400 dpi pixel."""
    spec = ExperimentSpec(kappa=kappa, n_particles=12, box_mm=(110.0, 80.0), n_steps=10, seed=0)
    exp = simulate(spec)
    assert exp.n_frames == spec.n_steps + 1
    assert all(s.converged for s in exp.solver), [(s.iterations, s.residual_N) for s in exp.solver]
    s = exp.summary()
    assert np.all(np.diff(s["phi"]) > 0)
    loaded = np.nonzero(s["P"] > 10.0)[0]
    assert len(loaded) >= 5 and np.all(np.diff(s["P"][loaded[0] :]) > 0)
    assert max(st.max_penetration_mm for st in exp.solver) < 10.6e-3 / 3
    assert s["vm_mean_soft"][-1] < 1.0


@pytest.mark.parametrize("steps", [[0], [1, 2], [0, 2, 3], [0, 3, 6], [0, 0]])
def test_framed_steps_must_be_evenly_spaced_from_zero(steps, tmp_path):
    from pipeline.demo import SceneConfig
    from pipeline.mechanical import make_mechanical_experiment

    with pytest.raises(ValueError, match="evenly spaced from 0"):
        make_mechanical_experiment(0.5, SceneConfig(kappa=(0.5,), n_particles=4, n_steps=4), tmp_path, steps=steps)
    assert not any(tmp_path.iterdir())  # refused before any work


def test_several_kappa_default_to_a_deep_compression_framed_every_other_step(tmp_path):
    """``[scene]``: one κ keeps 10 steps, every one framed; several κ of the mechanical model default to 40
    steps framed every other one (the κ report's fits need the packings well past jamming; a given ``n_steps``
    is framed at every step), the kinematic model and explicit values as given; ``make_mechanical_experiment(every=2)`` frames steps 0, 2, 4 of a
    4-step experiment (and of one that ends early, the steps it has) and moves the run's piston two steps a frame."""
    from pipeline.demo import SceneConfig, scene_config
    from pipeline.mechanical import make_mechanical_experiment

    one, several = scene_config({}), scene_config({"kappa": "0,0.5,1"})
    assert (one.piston_steps, one.stride) == (10, 1) and (several.piston_steps, several.stride) == (40, 2)
    assert (scene_config({"kappa": "0,1", "model": "kinematic"}).piston_steps, scene_config(
        {"kappa": "0,1", "model": "kinematic"}).stride) == (10, 1)
    mine = scene_config({"kappa": "0,1", "n_steps": 6, "frame_every": 3})
    assert (mine.piston_steps, mine.stride) == (6, 3)
    assert (scene_config({"kappa": "0,1", "n_steps": 6}).stride, scene_config({"frame_every": 2}).stride) == (1, 2)
    with pytest.raises(ValueError, match="frame_every"):
        scene_config({"frame_every": 0})
    exp = make_mechanical_experiment(1.0, SceneConfig(kappa=(1.0,), n_particles=4, n_steps=4), tmp_path,
                                     progress=False, every=2)  # soft grains: no rigid chain ends it early
    assert len(exp.frames) == 3 and "(3 framed, every 2)" in exp.summary
    assert exp.config.metrics.piston_step == pytest.approx(2 * 0.5 * 4.0)
    # two rigid grains lock the box past max_pressure_Pa after step 2: steps 0 and 2 framed
    short = make_mechanical_experiment(0.5, SceneConfig(kappa=(0.5,), n_particles=4, n_steps=4), tmp_path / "s",
                                       progress=False, every=2)
    assert [p.name for p in short.frames] == ["frame_000.tif", "frame_002.tif"] and "(2 framed" in short.summary
