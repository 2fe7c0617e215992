"""Rasteriser tests: the numba cpu backend against the torch reference, gradcheck, composite weights, geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pointgs_stages.splat import (
    Camera,
    composite_weights,
    project_gaussians,
    rasterize,
    render_gaussians,
    resolve_backend,
)
from pointgs_stages.splat.sh import SH_C0


def make_camera(width: int, height: int, focal: float = 40.0, dtype=torch.float32) -> Camera:
    """A camera at the origin looking down +z, principal point at the image centre."""
    k = torch.tensor([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]], dtype=dtype)
    return Camera(torch.eye(4, dtype=dtype), k, width, height)


def random_scene(n: int, channels: int, seed: int, dtype=torch.float32, spread: float = 1.0):
    """Random Gaussians in front of the camera: small and large, overlapping, some near-opaque."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g, dtype=dtype) * torch.tensor([1.6, 1.0, 2.0], dtype=dtype) * spread
    means = means + torch.tensor([-0.8 * spread, -0.5 * spread, 1.0], dtype=dtype)
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    log_scales = torch.log(torch.rand(n, 3, generator=g, dtype=dtype) * 0.06 + 0.004)
    opacity_logits = torch.randn(n, generator=g, dtype=dtype) * 1.5
    colors = torch.rand(n, channels, generator=g, dtype=dtype)
    return [means, quats, log_scales, opacity_logits, colors]


def render_and_grad(params, camera, backend, background=None, seed=0, outputs=("color", "alpha", "depth")):
    """Renders with ``backend`` (its projection and its rasteriser) and returns the raster and the gradients of a
    fixed random loss over ``outputs``."""
    leaves = [p.detach().clone().requires_grad_() for p in params]
    means, quats, log_scales, opacity_logits, colors = leaves
    projected = project_gaussians(means, quats, log_scales, camera, backend=backend)
    raster = rasterize(
        projected, torch.sigmoid(opacity_logits), colors, camera, backend=backend, background=background,
        return_contrib=True,
    )  # fmt: skip
    g = torch.Generator().manual_seed(seed)
    weights_color = torch.randn(raster.color.shape, generator=g, dtype=raster.color.dtype)
    weights_alpha = torch.randn(raster.alpha.shape, generator=g, dtype=raster.color.dtype)
    weights_depth = torch.randn(raster.depth.shape, generator=g, dtype=raster.color.dtype)
    weights = {"color": weights_color, "alpha": weights_alpha, "depth": weights_depth}
    loss = sum((getattr(raster, name) * weights[name]).sum() for name in outputs)
    grads = torch.autograd.grad(loss, leaves, allow_unused=True)
    grads = [torch.zeros_like(leaf) if grad is None else grad for leaf, grad in zip(leaves, grads)]
    return raster, grads


def assert_close(actual, expected, rtol=1.3e-6, atol=1e-5):
    """numpy's allclose check (torch.testing.assert_close imports torch.distributed, ~10 s here)."""
    np.testing.assert_allclose(
        torch.as_tensor(actual).detach().double().numpy(), torch.as_tensor(expected).detach().double().numpy(),
        rtol=rtol, atol=atol,
    )  # fmt: skip


def relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp_min(1e-12))


def assert_backends_agree(params, camera, background=None, isotropic=False, outputs=("color", "alpha", "depth")):
    ref, ref_grads = render_and_grad(params, camera, "reference", background, outputs=outputs)
    cpu, cpu_grads = render_and_grad(params, camera, "cpu", background, outputs=outputs)
    for name in ("color", "alpha", "depth", "contrib"):
        np.testing.assert_allclose(
            getattr(cpu, name).detach().numpy(), getattr(ref, name).detach().numpy(), rtol=1e-4, atol=1e-5, err_msg=name
        )
    names = ("means", "quats", "log_scales", "opacity_logits", "colors")
    for name, got, want in zip(names, cpu_grads, ref_grads):
        if name == "colors" and "color" not in outputs:  # alpha and depth do not depend on the colours
            assert got.abs().max() == 0 and want.abs().max() == 0
            continue
        if isotropic and name == "quats":  # rotating an isotropic Gaussian changes nothing: both are rounding noise
            assert got.abs().max() < 1e-5 and want.abs().max() < 1e-5
            continue
        assert want.abs().max() > 0, f"reference gradient of {name} is zero: the scene does not test it"
        assert relative_error(got, want) <= 1e-3, f"{name}: relative error {relative_error(got, want):.2e}"
    assert cpu.n_visited > 0
    return ref, cpu


@pytest.mark.parametrize("channels", [1, 3, 32])
@pytest.mark.parametrize("size", [(37, 23), (64, 48)])
def test_cpu_matches_reference_values_and_gradients(channels, size):
    width, height = size
    camera = make_camera(width, height)
    params = random_scene(150, channels, seed=channels * 100 + width)
    background = torch.linspace(0.1, 0.7, channels) if channels == 3 else None
    ref, _ = assert_backends_agree(params, camera, background)
    # the scene exercises the interesting branches: coverage, saturation and empty pixels
    assert ref.alpha.max() > 0.95 and ref.alpha.min() < 0.5


@pytest.mark.parametrize("channels", [1, 3, 32])
@pytest.mark.parametrize("outputs", [("color",), ("color", "depth"), ("alpha",)])
@pytest.mark.parametrize("background", [None, "zero", "grey"])
def test_cpu_gradients_of_losses_over_some_outputs_match_reference(channels, outputs, background):
    # a loss over the colour alone on a zero background (fit's) takes the backward without the depth and
    # final-transmittance terms; every other combination the general one
    camera = make_camera(40, 32)
    params = random_scene(120, channels, seed=7 * channels + len(outputs))
    fill = {None: None, "zero": torch.zeros(channels), "grey": torch.full((channels,), 0.4)}[background]
    assert_backends_agree(params, camera, fill, outputs=outputs)


def test_early_stop_on_opaque_stack_matches_reference():
    # 40 near-opaque Gaussians stacked on the same pixels: transmittance hits the 1e-4 floor early
    camera = make_camera(20, 20)
    n = 40
    means = torch.cat([torch.zeros(n, 2) + 0.02 * torch.randn(n, 2), torch.linspace(1, 3, n)[:, None]], 1)
    params = [means, torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1), torch.full((n, 3), math.log(0.1)),
              torch.full((n,), 3.0), torch.rand(n, 3)]  # fmt: skip
    ref, cpu = assert_backends_agree(params, camera, isotropic=True)
    assert float(ref.alpha.max()) > 1 - 1e-3
    assert float(ref.alpha.max()) <= 1 - 1e-4 + 1e-6  # stopped before T fell under 1e-4
    # the centre pixel stops after a handful of Gaussians although all 40 cover it
    projected = project_gaussians(*params[:3], camera)
    pixel, _, _ = composite_weights(projected, torch.sigmoid(params[3]), camera, backend="cpu", min_weight=0.0)
    assert 0 < int((pixel == 10 * 20 + 10).sum()) < 10


def test_culled_gaussians_behind_camera_and_off_screen():
    camera = make_camera(32, 24)
    params = random_scene(60, 3, seed=7)
    behind = torch.tensor([[0.0, 0.0, -1.0], [0.1, 0.0, 0.005], [0.0, 0.1, -5.0]])
    off_screen = torch.tensor([[5.0, 0.0, 1.0], [0.0, -4.0, 1.0], [-30.0, 20.0, 2.0]])
    extra = torch.cat([behind, off_screen])
    k = len(extra)
    full = [
        torch.cat([params[0], extra]),
        torch.cat([params[1], torch.tensor([[1.0, 0, 0, 0]]).repeat(k, 1)]),
        torch.cat([params[2], torch.full((k, 3), math.log(0.05))]),
        torch.cat([params[3], torch.full((k,), 2.0)]),
        torch.cat([params[4], torch.rand(k, 3)]),
    ]
    projected = project_gaussians(full[0], full[1], full[2], camera)
    assert (projected.radii[-k:] == 0).all()
    assert torch.isfinite(projected.means2d).all() and torch.isfinite(projected.conics).all()
    ref, cpu = assert_backends_agree(full, camera)
    kept, _ = render_and_grad(params, camera, "cpu")
    assert_close(cpu.color, kept.color)
    assert (cpu.contrib[-k:] == 0).all()
    _, grads = render_and_grad(full, camera, "cpu")
    assert all(torch.isfinite(g).all() for g in grads)
    assert (grads[0][-k:] == 0).all()


def test_gradcheck_cpu_function_float64():
    camera = make_camera(11, 9, focal=16.0, dtype=torch.float64)
    means, quats, log_scales, opacity_logits, colors = random_scene(5, 2, seed=3, dtype=torch.float64, spread=0.5)
    log_scales = log_scales + 1.0  # a few pixels wide, so every Gaussian covers several pixel centres
    projected = project_gaussians(means, quats, log_scales, camera)
    assert (projected.radii > 0).all()
    radii = projected.radii
    background = torch.tensor([0.2, 0.4], dtype=torch.float64)

    def cpu_raster(means2d, conics, opacities, colors, depths, background):
        from pointgs_stages.splat.cpu import _RasterizeFunction

        color, alpha, depth, _, _ = _RasterizeFunction.apply(
            means2d, conics, opacities, colors, depths, background, radii, camera.width, camera.height
        )
        return color, alpha, depth

    inputs = [projected.means2d.detach(), projected.conics.detach(), torch.sigmoid(opacity_logits).detach(),
              colors, projected.depths.detach(), background]  # fmt: skip
    inputs = [t.clone().requires_grad_() for t in inputs]
    assert torch.autograd.gradcheck(cpu_raster, inputs, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)

    def full_render(means, quats, log_scales, opacity_logits, colors, backend):
        raster = render_gaussians(means, quats, log_scales, opacity_logits, colors, camera, backend=backend)
        return raster.color, raster.alpha, raster.depth

    leaves = [t.clone().requires_grad_() for t in (means, quats, log_scales, opacity_logits, colors)]
    for backend in ("cpu", "reference"):
        assert torch.autograd.gradcheck(
            lambda *x: full_render(*x, backend), leaves, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True
        )


def test_cpu_render_without_gradient_equals_differentiable_render():
    # under no_grad the forward keeps no records for the backward: the images must not depend on that
    camera = make_camera(50, 40)
    params = [p.requires_grad_() for p in random_scene(200, 3, seed=21)]
    projected = project_gaussians(*params[:3], camera, backend="cpu")
    with_grad = rasterize(projected, torch.sigmoid(params[3]), params[4], camera, backend="cpu", return_contrib=True)
    with torch.no_grad():
        without = rasterize(projected, torch.sigmoid(params[3]), params[4], camera, backend="cpu", return_contrib=True)
    assert with_grad.color.requires_grad and not without.color.requires_grad
    for name in ("color", "alpha", "depth", "contrib"):
        assert torch.equal(getattr(with_grad, name).detach(), getattr(without, name)), name
    assert with_grad.n_visited == without.n_visited > 0


def test_cpu_kernels_compute_in_float64_for_float32_inputs():
    # the kernels read float32 arrays directly and do their arithmetic in float64, as for float64 inputs
    camera = make_camera(37, 23)
    scene64 = random_scene(150, 3, seed=8, dtype=torch.float64)
    projected = project_gaussians(*scene64[:3], camera, backend="cpu")
    opacities = torch.sigmoid(scene64[3])
    as32 = lambda t: t.detach().float().double()  # noqa: E731  (float32-representable float64 values)
    inputs64 = [as32(t).requires_grad_() for t in (projected.means2d, projected.conics, opacities, scene64[4], projected.depths)]
    inputs32 = [t.detach().float().requires_grad_() for t in inputs64]
    from pointgs_stages.splat.cpu import rasterize as cpu_rasterize

    outputs = {}
    for name, (means2d, conics, opacity, colors, depths) in (("64", inputs64), ("32", inputs32)):
        color, alpha, depth, contrib, _ = cpu_rasterize(means2d, conics, opacity, colors, depths, projected.radii, 37, 23)
        assert color.dtype == contrib.dtype == means2d.dtype
        grads = torch.autograd.grad(color.sum() + alpha.sum() + depth.sum(), [means2d, conics, opacity, colors, depths])
        outputs[name] = [color, alpha, depth, contrib, *grads]
    for got, want in zip(outputs["32"], outputs["64"]):
        assert got.dtype == torch.float32
        # the float64 results rounded once to float32
        assert torch.equal(got.detach(), want.detach().float())


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_composite_weights_reproduce_rasterize(backend):
    camera = make_camera(37, 23)
    means, quats, log_scales, opacity_logits, _ = random_scene(120, 1, seed=11)
    projected = project_gaussians(means, quats, log_scales, camera)
    opacities = torch.sigmoid(opacity_logits)
    features = torch.randn(len(means), 5)
    raster = rasterize(projected, opacities, features, camera, backend=backend)
    pixel, gaussian, weight = composite_weights(projected, opacities, camera, backend=backend, min_weight=0.0)
    assert pixel.dtype == gaussian.dtype == torch.int64 and weight.dtype == torch.float32
    matrix = torch.sparse_coo_tensor(torch.stack([pixel, gaussian]), weight, (37 * 23, len(means)))
    rendered = torch.sparse.mm(matrix, features).reshape(23, 37, 5)
    assert_close(rendered, raster.color, rtol=1e-4, atol=1e-5)
    # the default threshold keeps only weights >= 1/255 and is otherwise the same list
    pixel_t, gaussian_t, weight_t = composite_weights(projected, opacities, camera, backend=backend)
    assert len(weight_t) < len(weight) and (weight_t >= 1 / 255).all()
    assert len(weight_t) == int((weight >= 1 / 255).sum())


def test_composite_weights_cpu_equals_reference():
    camera = make_camera(40, 30)
    means, quats, log_scales, opacity_logits, _ = random_scene(100, 1, seed=5)
    projected = project_gaussians(means, quats, log_scales, camera)
    opacities = torch.sigmoid(opacity_logits)
    dense = {}
    for backend in ("cpu", "reference"):
        pixel, gaussian, weight = composite_weights(projected, opacities, camera, backend=backend)
        matrix = torch.zeros(40 * 30, len(means))
        matrix[pixel, gaussian] = weight
        dense[backend] = matrix
    assert_close(dense["cpu"], dense["reference"], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_single_gaussian_peaks_at_predicted_pixel(backend):
    width, height, focal = 41, 31, 50.0
    camera = make_camera(width, height, focal)
    # world point projecting to u = 27.5, v = 9.5: the centre of pixel (row 9, col 27)
    z = 2.0
    x, y = (27.5 - width / 2) * z / focal, (9.5 - height / 2) * z / focal
    means = torch.tensor([[x, y, z]])
    projected = project_gaussians(means, torch.tensor([[1.0, 0, 0, 0]]), torch.full((1, 3), math.log(0.04)), camera)
    assert_close(projected.means2d, torch.tensor([[27.5, 9.5]]))
    raster = rasterize(projected, torch.tensor([0.8]), torch.ones(1, 1), camera, backend=backend)
    row, col = divmod(int(raster.alpha.argmax()), width)
    assert (row, col) == (9, 27)
    assert float(raster.alpha.max()) == pytest.approx(0.8, rel=1e-5)
    assert float(raster.depth[9, 27]) == pytest.approx(0.8 * z, rel=1e-5)


def test_projection_of_isotropic_gaussian_matches_closed_form():
    # on the optical axis the Jacobian is diag(f/z, f/z): cov2d = (f s / z)^2 I + eps2d I
    camera = make_camera(64, 64, focal=60.0)
    scale, z = 0.05, 3.0
    projected = project_gaussians(
        torch.tensor([[0.0, 0.0, z]]), torch.tensor([[0.3, 0.1, -0.2, 0.5]]), torch.full((1, 3), math.log(scale)),
        camera,
    )  # fmt: skip
    variance = (60.0 * scale / z) ** 2 + 0.3
    assert_close(projected.conics, torch.tensor([[1 / variance, 0.0, 1 / variance]]))
    assert int(projected.radii[0]) == math.ceil(3 * math.sqrt(variance))
    assert_close(projected.depths, torch.tensor([z]))


def test_render_gaussians_sh_degree_zero_equals_rgb_features():
    camera = make_camera(30, 20)
    means, quats, log_scales, opacity_logits, rgb = random_scene(80, 3, seed=2)
    sh = ((rgb - 0.5) / SH_C0)[:, None, :]
    via_sh = render_gaussians(means, quats, log_scales, opacity_logits, sh, camera, backend="cpu", sh_degree=0)
    via_rgb = render_gaussians(means, quats, log_scales, opacity_logits, rgb, camera, backend="cpu")
    assert_close(via_sh.color, via_rgb.color)
    coefficients = torch.randn(80, 16, 3) * 0.2
    coefficients.requires_grad_()
    out = render_gaussians(means, quats, log_scales, opacity_logits, coefficients, camera, backend="cpu", sh_degree=3)
    out.color.sum().backward()
    assert coefficients.grad[:, 9:].abs().sum() > 0  # degree-3 bands reach the loss


def test_means2d_gradient_is_retained_for_densification():
    camera = make_camera(32, 32)
    means, quats, log_scales, opacity_logits, colors = random_scene(50, 3, seed=9)
    means.requires_grad_()
    projected = project_gaussians(means, quats, log_scales, camera)
    projected.means2d.retain_grad()
    raster = rasterize(projected, torch.sigmoid(opacity_logits), colors, camera, backend="cpu")
    raster.color.sum().backward()
    assert projected.means2d.grad is not None and projected.means2d.grad.abs().sum() > 0


def projection_case(n: int, dtype, seed: int = 0):
    """Gaussians that reach most branches of the projection: far outside the frustum (clamped Jacobian), tiny,
    elongated, and with a non-positive-definite 2D covariance (eps2d < 0 on a needle)."""
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g, dtype=dtype) * torch.tensor([1.0, 1.0, 0.5], dtype=dtype)
    means = means + torch.tensor([0.0, 0.0, 3.0], dtype=dtype)
    means[8:16, 0] = torch.linspace(8.0, 30.0, 8, dtype=dtype)  # x / z far beyond the clamp
    means[16:20, 1] = -12.0
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    log_scales = torch.randn(n, 3, generator=g, dtype=dtype) * 0.7 - 2.5
    log_scales[20:26] = torch.tensor([-0.5, -9.0, -9.0], dtype=dtype)  # needles
    return means, quats, log_scales


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("eps2d", [0.3, -0.2])
def test_cpu_projection_matches_torch_values_and_gradients(dtype, eps2d):
    from pointgs_stages.splat import cpu_projection, projection

    w2c = torch.eye(4, dtype=dtype)
    angle = 0.4
    w2c[:3, :3] = torch.tensor(
        [[math.cos(angle), 0, math.sin(angle)], [0, 1, 0], [-math.sin(angle), 0, math.cos(angle)]], dtype=dtype
    )
    w2c[:3, 3] = torch.tensor([0.2, -0.1, 0.4], dtype=dtype)
    camera = Camera(w2c, torch.tensor([[60.0, 0, 30.0], [0, 64.0, 26.0], [0, 0, 1]], dtype=dtype), 61, 47)
    means, quats, log_scales = projection_case(300, dtype)
    # the first 8 behind or just before the near plane in camera space
    in_camera = torch.stack([torch.zeros(8, dtype=dtype), torch.zeros(8, dtype=dtype), torch.linspace(-2.0, 0.009, 8, dtype=dtype)], 1)
    means[:8] = (in_camera - w2c[:3, 3]) @ w2c[:3, :3]
    base = (means, quats, log_scales)
    results = []
    for project in (projection.project_gaussians, cpu_projection.project_gaussians):
        leaves = [t.clone().requires_grad_() for t in base]
        out = project(*leaves, camera, eps2d=eps2d)
        g = torch.Generator().manual_seed(1)
        loss = sum((t * torch.randn(t.shape, generator=g, dtype=dtype)).sum() for t in (out.means2d, out.conics, out.depths))
        results.append((out, torch.autograd.grad(loss, leaves)))
    (want, want_grads), (got, got_grads) = results
    # torch computes in float32 there; near-singular covariances (eps2d < 0) amplify its rounding
    rtol = 1e-4 if dtype == torch.float32 else 1e-10
    for name in ("means2d", "conics", "depths"):
        np.testing.assert_allclose(getattr(got, name).detach().numpy(), getattr(want, name).detach().numpy(),
                                   rtol=rtol, atol=rtol, err_msg=name)  # fmt: skip
    # a radius can differ where float32 rounding crosses an integer; the branches must all be exercised
    assert (got.radii != want.radii).float().mean() < 0.01
    assert (want.radii[:8] == 0).all() and (want.radii > 0).sum() > 100
    if eps2d < 0:
        det = want.conics[:, 0] * want.conics[:, 2] - want.conics[:, 1] ** 2
        assert (det <= 0).any(), "no non-positive-definite covariance: the branch is not tested"
    for name, got_grad, want_grad in zip(("means", "quats", "log_scales"), got_grads, want_grads):
        assert want_grad.abs().max() > 0
        assert relative_error(got_grad, want_grad) <= (1e-4 if dtype == torch.float32 else 1e-9), name


def test_cpu_projection_gradcheck_float64():
    from pointgs_stages.splat import cpu_projection

    camera = make_camera(31, 27, focal=30.0, dtype=torch.float64)
    means, quats, log_scales = random_scene(12, 1, seed=5, dtype=torch.float64)[:3]
    means[0, 0] = 4.0  # outside the frustum: the clamped Jacobian

    def project(means, quats, log_scales):
        out = cpu_projection.project_gaussians(means, quats, log_scales, camera)
        return out.means2d, out.conics, out.depths

    leaves = [t.clone().requires_grad_() for t in (means, quats, log_scales)]
    assert torch.autograd.gradcheck(project, leaves, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_project_gaussians_dispatch():
    from pointgs_stages.splat import cpu_projection

    camera = make_camera(16, 16)
    means, quats, log_scales = random_scene(4, 1, seed=1)[:3]
    leaves = [t.clone().requires_grad_() for t in (means, quats, log_scales)]
    cpu_out = project_gaussians(*leaves, camera, backend="cpu")
    assert isinstance(cpu_out.means2d.grad_fn, torch.autograd.function.BackwardCFunction)
    assert type(cpu_out.means2d.grad_fn).__name__.startswith(cpu_projection._ProjectFunction.__name__)
    ref_out = project_gaussians(*leaves, camera, backend="reference")
    assert not type(ref_out.means2d.grad_fn).__name__.startswith("_ProjectFunction")
    # a camera that is being optimised gets the torch projection (the numba kernels treat it as a constant)
    moving = Camera(camera.world_to_camera.clone().requires_grad_(), camera.K, 16, 16)
    out = project_gaussians(*leaves, moving, backend="cpu")
    assert torch.autograd.grad(out.means2d.sum(), moving.world_to_camera)[0].abs().sum() > 0


def test_radix_argsort_is_a_stable_argsort():
    from pointgs_stages.splat.cpu_binning import _stable_argsort

    rng = np.random.default_rng(0)
    keys = np.concatenate([rng.normal(size=3000) * 10, rng.uniform(0.5, 9, 2000).astype(np.float32)])
    keys[::7] = keys[3]  # ties
    keys[::13] = 0.0
    keys[5::17] = -0.0
    keys[1::19] = np.float64(np.finfo(np.float64).max)
    keys[2::23] = -1e-300
    np.testing.assert_array_equal(_stable_argsort(keys), np.argsort(keys, kind="stable"))
    np.testing.assert_array_equal(_stable_argsort(np.zeros(5)), np.arange(5))
    assert len(_stable_argsort(np.zeros(0))) == 0


def test_fast_exp_matches_math_exp():
    from numba import njit

    from pointgs_stages.splat.cpu import _exp_nonpositive

    @njit
    def evaluate(x):
        out = np.empty_like(x)
        for i in range(x.shape[0]):
            out[i] = _exp_nonpositive(x[i])
        return out

    x = -np.concatenate([np.linspace(0.0, 60.0, 200_001), np.linspace(60.0, 689.0, 5000)])
    np.testing.assert_allclose(evaluate(x), np.exp(x), rtol=2e-11, atol=0)
    assert evaluate(np.array([-0.0]))[0] == 1.0 and evaluate(np.array([-800.0, -np.inf]))[0] == 0.0


def test_resolve_backend():
    assert resolve_backend("reference") == "reference"
    assert resolve_backend("cpu") == "cpu"
    if not torch.cuda.is_available():
        assert resolve_backend("auto") == "cpu"
    with pytest.raises(ValueError, match="unknown rasterizer backend"):
        resolve_backend("vulkan")


@pytest.mark.parametrize("backend", ["cpu", "reference"])
@pytest.mark.parametrize("share", [0.0, 0.05, 0.3, 1.0])
def test_composite_weights_of_some_pixels_equal_those_of_all(backend, share):
    # the cpu backend composites only the asked pixels; each pixel composites on its own, so their triplets must be
    # exactly those of the full list (same values, same order), on a scene dense enough to saturate pixels
    camera = make_camera(45, 33)
    means, quats, log_scales, opacity_logits, _ = random_scene(300, 1, seed=7)
    projected = project_gaussians(means, quats, log_scales, camera)
    opacities = torch.sigmoid(opacity_logits + 2.0)
    all_pixel, all_gaussian, all_weight = composite_weights(projected, opacities, camera, backend=backend)
    rng = np.random.default_rng(3)
    pixels = np.sort(rng.choice(45 * 33, size=int(share * 45 * 33), replace=False))
    pixel, gaussian, weight = composite_weights(projected, opacities, camera, backend=backend, pixels=pixels)
    keep = torch.from_numpy(np.isin(all_pixel.numpy(), pixels))
    assert torch.equal(pixel, all_pixel[keep])
    assert torch.equal(gaussian, all_gaussian[keep])
    assert torch.equal(weight, all_weight[keep])
