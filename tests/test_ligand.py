"""Checks of fipy_rafts.ligand: α_ξ(x, t) = k_b (Q_L/Q) ι(x) g(t) (model guide §4)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import gamma as gamma_dist

from fipy_rafts import MeshSpec, build_mesh
from fipy_rafts.ligand import (KERNELS, PATTERNS, GammaKernel, LigandSource, NoKernel, PulseTrainKernel,
                               StepKernel, make_kernel, make_ligand, make_pattern, register_kernel,
                               spot_centres, spot_pattern, user_pattern)
from fipy_rafts.scene import LigandConfig, Physics


@pytest.fixture(scope="module")
def disk():
    return build_mesh(MeshSpec(radius=5.0, cell_size=0.25))


# ---------------------------------------------------------------- time kernels
@pytest.mark.parametrize("shape, scale, delay", [(2.0, 200.0, 0.0), (3.5, 50.0, 100.0), (1.0, 300.0, 0.0)])
def test_gamma_kernel_is_the_gamma_density(shape, scale, delay):
    g = GammaKernel(shape, scale, delay)
    t = np.linspace(0.0, 4000.0, 801)
    assert np.allclose(g(t), gamma_dist.pdf(t - delay, shape, scale=scale), rtol=1e-12, atol=1e-300)
    total = quad(g, delay, delay + 60 * scale, limit=200)[0]
    assert total == pytest.approx(1.0, abs=1e-9)
    assert g.peak_time == pytest.approx(delay + (shape - 1) * scale)
    assert isinstance(g(10.0), float) and g(delay - 1.0) == 0.0


def test_step_and_pulse_train_have_unit_integral():
    step = StepKernel(duration=120.0, delay=30.0)
    assert quad(step, 0, 400, points=step.breakpoints())[0] == pytest.approx(1.0, abs=1e-12)
    assert step(29.9) == 0.0 and step(30.0) == pytest.approx(1 / 120) and step(150.0) == 0.0
    pulses = PulseTrainKernel(width=50.0, period=200.0, count=3, delay=10.0)
    edges = pulses.breakpoints()
    assert edges == (10.0, 60.0, 210.0, 260.0, 410.0, 460.0)
    total = sum(quad(pulses, a, b)[0] for a, b in zip(edges[::2], edges[1::2]))
    assert total == pytest.approx(1.0, abs=1e-12)
    t = np.array([0.0, 20.0, 100.0, 220.0, 300.0, 450.0, 620.0])
    assert np.allclose(pulses(t) * 150.0, [0, 1, 0, 1, 0, 1, 0])
    with pytest.raises(ValueError):
        PulseTrainKernel(width=50.0, period=20.0)


def test_kernels_from_config_and_registration():
    cfg = LigandConfig(kernel="gamma", kernel_shape=2.0, kernel_scale=200.0)
    assert make_kernel(cfg) == GammaKernel(2.0, 200.0, 0.0)
    assert isinstance(make_kernel(dataclasses.replace(cfg, kernel="none")), NoKernel)
    pulses = KERNELS["pulse-train"](cfg)
    assert pulses == PulseTrainKernel(200.0, 400.0, 3, 0.0)
    register_kernel("test-constant", lambda c: StepKernel(1e9, 0.0))
    try:
        assert KERNELS["test-constant"](cfg)(5.0) == pytest.approx(1e-9)
    finally:
        del KERNELS["test-constant"]
    with pytest.raises(TypeError):
        register_kernel("bad", 3.0)


# ---------------------------------------------------------------- spatial patterns
def test_spot_centres_reproducible_reference_numbers():
    # PCG64 + Generator.random is specified bit for bit: these numbers must hold on every machine
    centres = spot_centres(6, 0.8, 1, 5.0)
    expected = [[1.409392090871, -2.653704466195], [-3.446145504275, 2.211393399319],
                [-1.51787533009, -0.488906995941], [4.02956733018, 0.704814428803],
                [0.051766098404, -2.344787215191], [-2.654564662182, -0.648664022564]]
    assert np.allclose(centres, expected, rtol=0, atol=1e-11)
    assert np.all(np.hypot(*centres.T) <= 5.0 - 0.8)
    square = spot_centres(3, 0.5, 7, 2.0, "square")
    assert np.allclose(square, [[0.375286399814, 1.191641402909], [0.827057070736, -0.824378430028],
                                [-0.599501145266, 1.120660336189]], rtol=0, atol=1e-11)
    assert not np.allclose(spot_centres(6, 0.8, 2, 5.0), centres)


def test_spot_pattern_mean_one_and_shape(disk):
    pts, w = disk.cell_centers, disk.cell_areas
    iota = spot_pattern(pts, w, count=6, radius=0.8, background=0.2, seed=1, domain_radius=5.0)
    assert iota.shape == (disk.n_cells,)
    assert w @ iota / w.sum() == pytest.approx(1.0, rel=1e-13)
    assert np.all(iota > 0)
    assert np.array_equal(iota, spot_pattern(pts, w, 6, 0.8, 0.2, 1, 5.0))
    # unnormalised value at a centre is >= 1 + b, far from all centres it tends to b
    c = spot_centres(6, 0.8, 1, 5.0)
    near = np.argmin(np.hypot(*(pts - c[3]).T))
    assert iota[near] / iota.min() > (1 + 0.2) / (0.2 + 0.5)
    # zero background: the pattern vanishes (to round-off) far from the spots
    bare = spot_pattern(pts, w, 1, 0.3, 0.0, 1, 5.0)
    assert bare.min() < 1e-12 * bare.max()


def test_uniform_file_and_user_patterns(disk, tmp_path):
    pts, w = disk.cell_centers, disk.cell_areas
    cfg = LigandConfig(pattern="uniform")
    assert np.array_equal(make_pattern(cfg, pts, w, 5.0), np.ones(disk.n_cells))
    raw = 1.0 + pts[:, 0] ** 2
    path = tmp_path / "iota.npy"
    np.save(path, raw)
    from_file = make_pattern(dataclasses.replace(cfg, pattern="file", pattern_file=str(path)), pts, w, 5.0)
    from_function = user_pattern(lambda x, y: 1.0 + x ** 2, pts, w)
    from_array = user_pattern(raw, pts, w)
    assert np.allclose(from_file, raw / (w @ raw / w.sum()), rtol=1e-14)
    assert np.array_equal(from_function, from_array) and np.allclose(from_file, from_array, rtol=1e-14)
    assert user_pattern(lambda x, y: 2.0, pts, w) == pytest.approx(np.ones(disk.n_cells))
    with pytest.raises(ValueError):
        user_pattern(-raw, pts, w)
    with pytest.raises(ValueError):
        user_pattern(raw[:-1], pts, w)
    assert set(PATTERNS) >= {"uniform", "spots", "file"}


# ---------------------------------------------------------------- the source
def test_alpha_is_kb_amount_pattern_kernel(disk):
    physics = Physics()
    cfg = LigandConfig(amount_ratio=0.6, kernel="gamma", kernel_shape=2.0, kernel_scale=200.0,
                       pattern="spots", spot_count=6, spot_radius=0.8, background=0.2, seed=1)
    src = make_ligand(cfg, physics, disk.cell_centers, disk.cell_areas, 5.0)
    t = 250.0
    g = t * np.exp(-t / 200.0) / 200.0 ** 2
    iota = spot_pattern(disk.cell_centers, disk.cell_areas, 6, 0.8, 0.2, 1, 5.0)
    assert np.allclose(src.alpha(t), 5.18 * 0.6 * iota * g, rtol=1e-13)
    assert src.amplitude(t) == pytest.approx(5.18 * 0.6 * g, rel=1e-13)
    # domain mean of alpha is the amplitude; the time integral of the mean is k_b Q_L/Q
    a = disk.cell_areas
    assert a @ src.alpha(t) / a.sum() == pytest.approx(src.amplitude(t), rel=1e-12)
    assert quad(src.amplitude, 0, 20000, limit=200)[0] == pytest.approx(5.18 * 0.6, rel=1e-9)
    uniform = make_ligand(cfg, physics)               # no points: well-mixed scalar source
    assert isinstance(uniform.alpha(t), float) and uniform.alpha(t) == pytest.approx(src.amplitude(t))
    direct = LigandSource(PulseTrainKernel(10.0, 20.0, 2), np.full(4, 1.0), 2.0, 0.5)
    assert np.allclose(direct.alpha(5.0), 2.0 * 0.5 / 20.0)
