"""xsrl_jax.nets: shapes and parameter counts of spec 3.2, PyTorch semantics of every layer (numpy references),
"fast" == "lax" (values and gradients), PyTorch-default initialisation, tanh-Gaussian sampling (spec 3.3)."""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from xsrl_jax import nets as N
from xsrl_jax.nets import formulations
from xsrl_jax.algos import xsrl

DN = ("NHWC", "HWIO", "NHWC")


def rel_err(a, b) -> float:
    """max |a - b| / max |b|."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))


def assert_trees_close(a, b, rel=1e-5):
    la, ta = jax.tree_util.tree_flatten_with_path(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for (path, x), y in zip(la, lb):
        assert x.shape == y.shape, path
        assert rel_err(x, y) <= rel, (jax.tree_util.keystr(path), rel_err(x, y))


def shapes(tree):
    return jax.tree_util.tree_map(lambda x: tuple(x.shape), tree)


# --------------------------------------------------------------------------------------------------------------
# Parameter counts, kernel shapes, output shapes
# --------------------------------------------------------------------------------------------------------------


def _linear_count(dims):
    return sum(a * b + b for a, b in zip(dims[:-1], dims[1:]))


def _conv_count(chans, k=5):
    return sum(a * b * k * k + b for a, b in zip(chans[:-1], chans[1:]))


def expected_param_counts(n_stack, s, a, alpha_dim=30, beta_hidden=(128, 256, 32)):
    """Parameter counts of the original PyTorch modules, from the layer shapes of spec 3.2."""
    c = 3 * n_stack
    return {
        "alpha": _conv_count([c, 32, 64, 128, 256, 1024]) + _linear_count([1024, 256, 32, alpha_dim]),
        "beta": _linear_count([s + a, *beta_hidden, s + a]),
        "gamma": _linear_count([alpha_dim + s + a, 128, 512, 128, s]),
        "omega": _linear_count([s, 32, 256, 1024, 4096]) + _conv_count([256, 128, 64, 32, c]),
        "inverse": _linear_count([2 * s, 128, 512, 128, a]),
        "policy": _linear_count([s, 128, 512]) + 2 * _linear_count([512, 128, a]),
    }


def param_count(params) -> int:
    return int(sum(np.prod(np.shape(leaf)) for leaf in jax.tree_util.tree_leaves(params)))


def spec_kernel_shapes(n_stack, s, a, alpha_dim=30, beta_hidden=(128, 256, 32)):
    """Kernel shapes written out from spec 3.2 (Flax layouts: Dense (in, out), Conv (5, 5, in, out),
    ConvTranspose (5, 5, out, in)); every layer also has a bias of its out size."""
    c = 3 * n_stack
    dense = lambda dims: [(i, o) for i, o in zip(dims[:-1], dims[1:])]  # noqa: E731
    return {
        "alpha": {
            **{f"Conv_{i}": (5, 5, ci, co) for i, (ci, co) in enumerate(dense([c, 32, 64, 128, 256, 1024]))},
            **{f"head/Dense_{i}": sh for i, sh in enumerate(dense([1024, 256, 32, alpha_dim]))},
        },
        "beta": {f"Dense_{i}": sh for i, sh in enumerate(dense([s + a, *beta_hidden, s + a]))},
        "gamma": {f"Dense_{i}": sh for i, sh in enumerate(dense([alpha_dim + s + a, 128, 512, 128, s]))},
        "omega": {
            **{f"Dense_{i}": sh for i, sh in enumerate(dense([s, 32, 256, 1024, 4096]))},
            **{f"ConvT_{i}": (5, 5, co, ci) for i, (ci, co) in enumerate(dense([256, 128, 64, 32, c]))},
        },
        "inverse": {f"Dense_{i}": sh for i, sh in enumerate(dense([2 * s, 128, 512, 128, a]))},
        "policy": {
            "trunk_0": (s, 128), "trunk_1": (128, 512),
            "mu_0": (512, 128), "mu_1": (128, a),
            "log_std_0": (512, 128), "log_std_1": (128, a),
        },
    }


def training_networks(n_stack, s, a, beta_hidden=(128, 256, 32), impl="auto", key=jax.random.PRNGKey(0)):
    """The networks and parameters as training builds them (xsrl.make_nets, xsrl.init), ``{name: variables}``
    (one policy of the stacked ones)."""
    cfg = xsrl.XSRLConfig(state_dim=s, beta_hidden=tuple(beta_hidden), impl=impl)
    spec = xsrl.Spec(n_stack=n_stack, action_dim=a)
    st = xsrl.init(cfg, spec, key)
    params = {**st.phi, "omega": st.omega, "inverse": st.iota, "policy": jax.tree.map(lambda x: x[0], st.pi)}
    return xsrl.make_nets(cfg, spec), params


def network_inputs(n_stack, s, a, alpha_dim=30, batch=1):
    z = lambda *shape: jnp.zeros(shape, jnp.float32)  # noqa: E731
    return {"alpha": z(batch, 64, 64, 3 * n_stack), "beta": z(batch, s + a), "gamma": z(batch, alpha_dim + s + a),
            "omega": z(batch, s), "inverse": z(batch, 2 * s), "policy": z(batch, s)}


@pytest.fixture(scope="module", params=[(3, 20, 6, (128, 256, 32)), (1, 20, 2, (128, 512, 32))],
                ids=["stack3_S20_A6_code_beta", "stack1_S20_A2_paper_beta"])
def built(request):
    n_stack, s, a, beta_hidden = request.param
    nets, params = training_networks(n_stack, s, a, beta_hidden)
    return (n_stack, s, a, beta_hidden), nets, params


def test_param_counts_and_kernel_shapes(built):
    (n_stack, s, a, beta_hidden), nets, params = built
    expected = expected_param_counts(n_stack, s, a, beta_hidden=beta_hidden)
    assert set(expected) == set(N.Networks._fields) == set(params)
    assert nets.beta.hidden == tuple(beta_hidden)
    for name, kernels in spec_kernel_shapes(n_stack, s, a, beta_hidden=beta_hidden).items():
        assert param_count(params[name]) == expected[name], name
        flat = {
            "/".join(k.key for k in path[:-1]): tuple(leaf.shape)
            for path, leaf in jax.tree_util.tree_flatten_with_path(params[name]["params"])[0]
            if path[-1].key == "kernel"
        }
        assert flat == kernels, name
        for layer, kshape in kernels.items():  # bias: one per out feature / channel
            node = params[name]["params"]
            for part in layer.split("/"):
                node = node[part]
            out = kshape[-1] if len(kshape) == 2 or not layer.startswith("ConvT") else kshape[2]
            assert node["bias"].shape == (out,), (name, layer)
        assert sum(int(np.prod(k)) + (k[2] if len(k) == 4 and "ConvT" in layer else k[-1])
                   for layer, k in kernels.items()) == expected[name]


def test_expected_counts_by_hand():
    # a few totals worked out by hand for n_stack=3, S=20, A=6
    e = expected_param_counts(3, 20, 6)
    assert e["beta"] == 26 * 128 + 128 + 128 * 256 + 256 + 256 * 32 + 32 + 32 * 26 + 26
    assert expected_param_counts(3, 20, 6, beta_hidden=(128, 512, 32))["beta"] == \
        26 * 128 + 128 + 128 * 512 + 512 + 512 * 32 + 32 + 32 * 26 + 26
    assert e["policy"] == 20 * 128 + 128 + 128 * 512 + 512 + 2 * (512 * 128 + 128 + 128 * 6 + 6)
    assert e["alpha"] == (9 * 32 + 32 * 64 + 64 * 128 + 128 * 256 + 256 * 1024) * 25 + (32 + 64 + 128 + 256 + 1024) + (
        1024 * 256 + 256 + 256 * 32 + 32 + 32 * 30 + 30)


def test_output_shapes_b2(built):
    (n_stack, s, a, _), nets, params = built
    inputs = network_inputs(n_stack, s, a, batch=2)
    out = {name: getattr(nets, name).apply(params[name], inputs[name]) for name in N.Networks._fields}
    assert out["alpha"].shape == (2, 30)
    assert out["beta"].shape == (2, s + a)
    assert out["gamma"].shape == (2, s)
    assert out["omega"].shape == (2, 64, 64, 3 * n_stack)
    assert out["inverse"].shape == (2, a)
    mu, log_std = out["policy"]
    assert mu.shape == log_std.shape == (2, a)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(out))


def test_same_param_tree_for_every_impl():
    key = jax.random.PRNGKey(3)
    trees = {impl: jax.eval_shape(lambda: training_networks(3, 20, 6, impl=impl, key=key)[1])
             for impl in ("lax", "fast", "matmul", "auto")}
    assert shapes(trees["lax"]) == shapes(trees["fast"]) == shapes(trees["matmul"]) == shapes(trees["auto"])
    # and the same values: a checkpoint works with either impl
    pa = N.Alpha(init="torch", impl="lax").init(key, jnp.zeros((1, 64, 64, 9)))
    pb = N.Alpha(init="torch", impl="fast").init(key, jnp.zeros((1, 64, 64, 9)))
    assert_trees_close(pa, pb, rel=0)


def test_init_keyword_and_module_init_method():
    m = N.MLP((8,), 3, init="flax")
    assert m.init_scheme == "flax" and N.MLP((8,), 3, "flax").init_scheme == "flax"
    p = m.init(jax.random.PRNGKey(0), jnp.zeros((1, 5)))  # nn.Module.init is not shadowed
    assert np.all(np.asarray(p["params"]["Dense_0"]["bias"]) == 0)
    assert m.clone().init_scheme == "flax"
    with pytest.raises(ValueError):
        N.MLP((8,), 3, init="xavier").init(jax.random.PRNGKey(0), jnp.zeros((1, 5)))
    with pytest.raises(ValueError):
        N.Alpha(impl="cudnn").init(jax.random.PRNGKey(0), jnp.zeros((1, 64, 64, 3)))


def test_auto_resolution():
    expect_cpu = jax.default_backend() == "cpu"
    for layer in (*N.AUTO_CPU, ""):
        assert N.resolve_impl("auto", layer) == (N.AUTO_CPU.get(layer, "fast") if expect_cpu else "lax")
        assert N.resolve_impl("lax", layer) == "lax" and N.resolve_impl("fast", layer) == "fast"
    assert set(N.AUTO_CPU.values()) <= {"lax", "fast"}
    big = N.AUTO_CPU_LARGE_B
    for layer in N.AUTO_CPU:  # the large-batch choice applies from AUTO_CPU_LARGE_B images per call on
        want = N.AUTO_CPU_LARGE.get(layer, N.AUTO_CPU[layer]) if expect_cpu else "lax"
        assert N.resolve_impl("auto", layer, big) == want
        assert N.resolve_impl("auto", layer, big - 1) == N.resolve_impl("auto", layer)
    assert N.resolve_impl("lax", "alpha_conv1", big) == "lax"
    # a population's programs (members under vmap): no convolution op on CPU, the user's choice otherwise
    assert N.members_impl("auto") == ("matmul" if expect_cpu else "auto")
    assert [N.members_impl(i) for i in ("lax", "fast", "matmul")] == ["lax", "fast", "matmul"]


# --------------------------------------------------------------------------------------------------------------
# PyTorch semantics: numpy float64 references of Conv2d / ConvTranspose2d / the whole alpha and omega (NCHW)
# --------------------------------------------------------------------------------------------------------------


def np_conv2d(x, w, b, stride, pad):
    """torch.nn.functional.conv2d: x (B, C, H, W), w (O, C, k, k)."""
    k = w.shape[-1]
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    ho = (x.shape[2] + 2 * pad - k) // stride + 1
    wo = (x.shape[3] + 2 * pad - k) // stride + 1
    y = np.zeros((x.shape[0], w.shape[0], ho, wo))
    for u in range(k):
        for v in range(k):
            patch = xp[:, :, u : u + stride * (ho - 1) + 1 : stride, v : v + stride * (wo - 1) + 1 : stride]
            y += np.einsum("bchw,oc->bohw", patch, w[:, :, u, v])
    return y + b[None, :, None, None]


def np_conv_transpose2d(x, w, b, stride=2, pad=2, output_padding=1):
    """torch.nn.functional.conv_transpose2d by its scatter definition: x (B, Ci, H, W), w (Ci, Co, k, k)."""
    bsz, _, h, wd = x.shape
    k = w.shape[-1]
    full = np.zeros((bsz, w.shape[1], (h - 1) * stride + k, (wd - 1) * stride + k))
    for u in range(k):
        for v in range(k):
            full[:, :, u : u + stride * (h - 1) + 1 : stride, v : v + stride * (wd - 1) + 1 : stride] += np.einsum(
                "bihw,io->bohw", x, w[:, :, u, v])
    ho = (h - 1) * stride - 2 * pad + k + output_padding
    wo = (wd - 1) * stride - 2 * pad + k + output_padding
    return full[:, :, pad : pad + ho, pad : pad + wo] + b[None, :, None, None]


def torch_conv_weight(kernel):  # Flax (5, 5, in, out) -> torch Conv2d (out, in, 5, 5)
    return np.asarray(kernel, np.float64).transpose(3, 2, 0, 1)


def torch_convt_weight(kernel):  # this module's (5, 5, out, in) -> torch ConvTranspose2d (in, out, 5, 5)
    return np.asarray(kernel, np.float64).transpose(3, 2, 0, 1)


def np_lrelu(x):
    return np.where(x >= 0, x, N.LEAKY * x)


def np_mlp(p, x, names, last_act=False):
    for i, n in enumerate(names):
        x = x @ np.asarray(p[n]["kernel"], np.float64) + np.asarray(p[n]["bias"], np.float64)
        if i < len(names) - 1 or last_act:
            x = np_lrelu(x)
    return x


def np_alpha(p, o_nhwc):
    x = np.asarray(o_nhwc, np.float64).transpose(0, 3, 1, 2)
    for i in range(4):
        layer = p[f"Conv_{i}"]
        x = np_lrelu(np_conv2d(x, torch_conv_weight(layer["kernel"]), np.asarray(layer["bias"]), 2, 2))
    x = np_conv2d(x, torch_conv_weight(p["Conv_4"]["kernel"]), np.asarray(p["Conv_4"]["bias"]), 1, 2).mean(axis=(2, 3))
    return np_mlp(p["head"], x, ["Dense_0", "Dense_1", "Dense_2"])


def np_omega(p, s):
    x = np_mlp(p, np.asarray(s, np.float64), ["Dense_0", "Dense_1", "Dense_2"])  # no activation after Dense_2
    x = np_lrelu(np_mlp(p, x, ["Dense_3"]))
    x = x.reshape(x.shape[0], 256, 4, 4)  # torch .view(-1, 256, 4, 4)
    for i in range(4):
        x = np_conv_transpose2d(x, torch_convt_weight(p[f"ConvT_{i}"]["kernel"]), np.asarray(p[f"ConvT_{i}"]["bias"]))
        if i < 3:
            x = np_lrelu(x)
    return x.transpose(0, 2, 3, 1)


@pytest.mark.parametrize("impl", ["lax", "fast", "auto"])
def test_alpha_omega_match_pytorch_semantics(impl):
    key = jax.random.PRNGKey(1)
    o = jax.random.uniform(key, (2, 64, 64, 9))
    s = jax.random.normal(key, (2, 20))
    alpha, omega = N.Alpha(30, impl=impl), N.Omega(9, impl=impl)
    pa, po = alpha.init(key, o), omega.init(key, s)
    assert rel_err(alpha.apply(pa, o), np_alpha(pa["params"], o)) < 1e-5
    assert rel_err(omega.apply(po, s), np_omega(po["params"], s)) < 1e-5


@pytest.mark.parametrize("hw", [(8, 8), (7, 10)])
def test_layer_references(hw):
    """The lax formulations equal PyTorch's Conv2d(k5, s2, p2) / ConvTranspose2d(k5, s2, p2, op1) definitions."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2, *hw, 6)).astype(np.float32)
    wc = rng.standard_normal((5, 5, 6, 4)).astype(np.float32)
    wt = rng.standard_normal((5, 5, 4, 6)).astype(np.float32)
    x_nchw = x.astype(np.float64).transpose(0, 3, 1, 2)
    zero = np.zeros(4)
    ref_c = np_conv2d(x_nchw, torch_conv_weight(wc), zero, 2, 2).transpose(0, 2, 3, 1)
    ref_t = np_conv_transpose2d(x_nchw, torch_convt_weight(wt), zero).transpose(0, 2, 3, 1)
    assert ref_t.shape == (2, 2 * hw[0], 2 * hw[1], 4)
    for f in (N.conv_s2_lax, N.conv_s2_im2col):
        assert rel_err(f(x, wc), ref_c) < 1e-5
    for f in (N.conv_transpose_lax, N.conv_transpose_subpixel, N.conv_transpose_subpixel_im2col):
        assert rel_err(f(x, wt), ref_t) < 1e-5
    # nn.ConvTranspose with the documented padding and transpose_kernel=True is the same layer
    m = nn.ConvTranspose(4, (5, 5), strides=(2, 2), padding=N.CONVT_PADDING, transpose_kernel=True, use_bias=False)
    assert rel_err(m.apply({"params": {"kernel": wt}}, x), ref_t) < 1e-5
    m = nn.Conv(4, (5, 5), strides=(2, 2), padding=((2, 2), (2, 2)), use_bias=False)
    assert rel_err(m.apply({"params": {"kernel": wc}}, x), ref_c) < 1e-5


# --------------------------------------------------------------------------------------------------------------
# "fast" == "lax": each reformulated layer (values, input and kernel gradients) and the whole alpha / omega
# --------------------------------------------------------------------------------------------------------------


def randn(rng: np.random.Generator, shape, scale: float = 1.0) -> jax.Array:
    """Standard-normal float32 test data drawn by numpy: ``jax.random.normal`` compiles a program per shape."""
    return jnp.asarray(scale * rng.standard_normal(shape), jnp.float32)


@jax.jit(static_argnums=0)
def _value_and_grads(f, x, w, ct):
    y, vjp = jax.vjp(f, x, w)
    return (y, *vjp(ct))


@pytest.mark.parametrize(
    "name, xshape, wshape, fast, direct",
    [
        ("conv_s2 8x8", (3, 8, 8, 16), (5, 5, 16, 24), N.conv_s2_im2col,
         lambda x, w: lax.conv_general_dilated(x, w, (2, 2), ((2, 2), (2, 2)), dimension_numbers=DN)),
        ("conv_s2 odd", (2, 9, 7, 3), (5, 5, 3, 8), N.conv_s2_im2col,
         lambda x, w: lax.conv_general_dilated(x, w, (2, 2), ((2, 2), (2, 2)), dimension_numbers=DN)),
        ("conv_gap 4x4", (3, 4, 4, 32), (5, 5, 32, 48), N.conv_gap_linear,
         lambda x, w: lax.conv_general_dilated(x, w, (1, 1), ((2, 2), (2, 2)), dimension_numbers=DN).mean((1, 2))),
        ("conv_gap 3x6", (2, 3, 6, 8), (5, 5, 8, 16), N.conv_gap_linear,
         lambda x, w: lax.conv_general_dilated(x, w, (1, 1), ((2, 2), (2, 2)), dimension_numbers=DN).mean((1, 2))),
        ("conv_gap W_eff 4x4", (3, 4, 4, 32), (5, 5, 32, 48), N.conv_gap_linear_weff,
         lambda x, w: lax.conv_general_dilated(x, w, (1, 1), ((2, 2), (2, 2)), dimension_numbers=DN).mean((1, 2))),
        ("conv_t 4x4", (3, 4, 4, 32), (5, 5, 16, 32), N.conv_transpose_subpixel,
         lambda x, w: lax.conv_transpose(x, w, (2, 2), ((2, 3), (2, 3)), dimension_numbers=DN, transpose_kernel=True)),
        ("conv_t 5x3", (2, 5, 3, 6), (5, 5, 4, 6), N.conv_transpose_subpixel,
         lambda x, w: lax.conv_transpose(x, w, (2, 2), ((2, 3), (2, 3)), dimension_numbers=DN, transpose_kernel=True)),
        ("conv_t im2col 4x4", (3, 4, 4, 32), (5, 5, 16, 32), N.conv_transpose_subpixel_im2col,
         lambda x, w: lax.conv_transpose(x, w, (2, 2), ((2, 3), (2, 3)), dimension_numbers=DN, transpose_kernel=True)),
    ],
)
def test_reformulated_layer_matches_lax(name, xshape, wshape, fast, direct):
    rng = np.random.default_rng(7)
    x = randn(rng, xshape)
    w = randn(rng, wshape, 1 / math.sqrt(np.prod(wshape[:-1])))
    y_ref = direct(x, w)
    ct = randn(rng, y_ref.shape)
    got = _value_and_grads(fast, x, w, ct)
    ref = _value_and_grads(direct, x, w, ct)
    for tag, a, b in zip(("value", "d/dx", "d/dw"), got, ref):
        assert a.shape == b.shape, (name, tag)
        assert rel_err(a, b) < 1e-5, (name, tag, rel_err(a, b))


def test_conv_gap_tap_table():
    m = formulations._tap_table(4, 5)  # input pixel p meets kernel tap u: p - u + 2 in [0, 4)
    assert m.tolist() == [[1, 1, 1, 0, 0], [1, 1, 1, 1, 0], [0, 1, 1, 1, 1], [0, 0, 1, 1, 1]]


def test_alpha_fast_equals_lax_values_and_grads():
    key = jax.random.PRNGKey(11)
    o = jax.random.uniform(key, (2, 64, 64, 9))
    ct = jax.random.normal(jax.random.PRNGKey(12), (2, 30))
    params = N.Alpha(30, impl="lax").init(key, o)
    res = {}
    for impl in ("lax", "fast", "auto"):
        res[impl] = _value_and_grads(N.Alpha(30, impl=impl).apply, params, o, ct)
    for impl in ("fast", "auto"):
        assert rel_err(res[impl][0], res["lax"][0]) < 1e-5
        assert_trees_close(res[impl][1], res["lax"][1], rel=1e-5)
        assert rel_err(res[impl][2], res["lax"][2]) < 1e-5


def test_omega_fast_and_matmul_equal_lax_values_and_grads():
    key = jax.random.PRNGKey(13)
    s = jax.random.normal(key, (2, 20))
    ct = jax.random.normal(jax.random.PRNGKey(14), (2, 64, 64, 9))
    params = N.Omega(9, impl="lax").init(key, s)
    res = {}
    for impl in ("lax", "fast", "matmul"):  # (auto == fast for every omega layer on CPU)
        res[impl] = _value_and_grads(N.Omega(9, impl=impl).apply, params, s, ct)
    for impl in ("fast", "matmul"):
        assert rel_err(res[impl][0], res["lax"][0]) < 1e-5
        assert_trees_close(res[impl][1], res["lax"][1], rel=1e-5)
        assert rel_err(res[impl][2], res["lax"][2]) < 1e-5


# --------------------------------------------------------------------------------------------------------------
# Initialisation
# --------------------------------------------------------------------------------------------------------------


def _check_uniform(x, bound, n_min_close=0.99):
    x = np.asarray(x)
    assert np.max(np.abs(x)) <= bound
    assert np.max(np.abs(x)) >= n_min_close * bound
    assert abs(np.std(x) - bound / math.sqrt(3)) < 0.02 * bound / math.sqrt(3) + 3 * bound / math.sqrt(x.size)
    assert abs(np.mean(x)) < 4 * bound / math.sqrt(3 * x.size)


def test_torch_init_bounds():
    key = jax.random.PRNGKey(5)
    om = N.Omega(9).init(key, jnp.zeros((1, 20)))["params"]
    al = N.Alpha(30).init(key, jnp.zeros((1, 64, 64, 9)))["params"]
    # Linear(1024 -> 4096): weight and bias U(-1/32, 1/32)
    _check_uniform(om["Dense_3"]["kernel"], 1 / math.sqrt(1024))
    _check_uniform(om["Dense_3"]["bias"], 1 / math.sqrt(1024))
    # Conv2d(256 -> 1024, k5): fan_in = 256 * 25
    _check_uniform(al["Conv_4"]["kernel"], 1 / math.sqrt(256 * 25))
    _check_uniform(al["Conv_4"]["bias"], 1 / math.sqrt(256 * 25))
    # ConvTranspose2d(256 -> 128, k5): PyTorch's fan_in is out_channels * k * k = 128 * 25 (not 256 * 25)
    k = np.asarray(om["ConvT_0"]["kernel"])
    assert k.shape == (5, 5, 128, 256)
    _check_uniform(k, 1 / math.sqrt(128 * 25))
    assert np.max(np.abs(k)) > 1.3 / math.sqrt(256 * 25)  # clearly above the in_channels-based bound
    b = np.asarray(om["ConvT_0"]["bias"])
    assert 0.9 / math.sqrt(128 * 25) < np.max(np.abs(b)) <= 1 / math.sqrt(128 * 25)
    # ConvTranspose2d(32 -> 9): fan_in = 9 * 25
    _check_uniform(om["ConvT_3"]["kernel"], 1 / math.sqrt(9 * 25))
    assert np.max(np.abs(om["ConvT_3"]["bias"])) <= 1 / math.sqrt(9 * 25)
    # the helpers themselves
    w = N.torch_dense_init(key, (300, 2000))
    _check_uniform(w, 1 / math.sqrt(300))
    _check_uniform(N.torch_conv_transpose_init(key, (5, 5, 16, 64)), 1 / math.sqrt(16 * 25))
    _check_uniform(N.torch_bias_init(300)(key, (20000,)), 1 / math.sqrt(300))


def test_flax_init():
    om = N.Omega(9, init="flax").init(jax.random.PRNGKey(5), jnp.zeros((1, 20)))["params"]
    for layer in om.values():
        assert np.all(np.asarray(layer["bias"]) == 0)
    assert abs(np.std(om["Dense_3"]["kernel"]) * math.sqrt(1024) - 1) < 0.02
    # same fan_in convention as nn.ConvTranspose(transpose_kernel=True): kernel (5, 5, out, in) -> out * 25
    assert abs(np.std(om["ConvT_0"]["kernel"]) * math.sqrt(128 * 25) - 1) < 0.02


# --------------------------------------------------------------------------------------------------------------
# Policy, sampling, log-prob
# --------------------------------------------------------------------------------------------------------------


def test_policy_clamps_log_std():
    pol = N.Policy(3)
    p = pol.init(jax.random.PRNGKey(0), jnp.zeros((1, 20)))
    s = jax.random.normal(jax.random.PRNGKey(1), (4, 20))
    for bias, expect in ((100.0, 2.0), (-100.0, -10.0)):
        q = jax.tree_util.tree_map(lambda x: x, p)
        q["params"]["log_std_1"]["bias"] = jnp.full((3,), bias)
        mu, log_std = pol.apply(q, s)
        assert mu.shape == (4, 3)
        np.testing.assert_array_equal(np.asarray(log_std), expect)
    _, log_std = pol.apply(p, s)
    assert np.all(np.abs(np.asarray(log_std)) < 2)  # unclamped at init


def sample_action(mu, log_std, key):
    """A reparametrised tanh-Gaussian sample from a key (as xsrl.act draws its noise)."""
    return N.tanh_gaussian(mu, log_std, jax.random.normal(key, mu.shape, mu.dtype))


def np_tanh_gaussian_logpdf(a, mu, log_std):
    """Exact log-density of a = tanh(x), x ~ N(mu, sigma^2) (change of variables), float64."""
    a, mu, log_std = (np.asarray(v, np.float64) for v in (a, mu, log_std))
    x = np.arctanh(a)
    sigma = np.exp(log_std)
    log_n = -0.5 * ((x - mu) / sigma) ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    return np.sum(log_n - np.log1p(-(a**2)), axis=-1)


def test_sample_action_log_prob_and_reparametrisation():
    b, a_dim = 256, 6
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(21), 3)
    mu = 0.5 * jax.random.normal(k1, (b, a_dim))
    log_std = jax.random.uniform(k2, (b, a_dim), minval=-2.0, maxval=-0.5)
    act, logp = sample_action(mu, log_std, k3)
    assert act.shape == (b, a_dim) and logp.shape == (b,)
    assert act.dtype == jnp.float32 and logp.dtype == jnp.float32
    assert np.all(np.abs(np.asarray(act)) < 1)
    ref = np_tanh_gaussian_logpdf(act, mu, log_std)
    # the +1e-6 of the original formula changes each of the 6 log terms by <= 1e-6 / (1 - a^2)
    slack = np.sum(1e-6 / (1 - np.asarray(act, np.float64) ** 2), axis=-1)
    assert np.all(np.abs(np.asarray(logp, np.float64) - ref) <= 2e-4 + 1.5 * slack)
    assert np.max(np.abs(np.asarray(logp) - ref)) > 0  # not trivially identical code
    # deterministic given the key; different keys differ
    np.testing.assert_array_equal(np.asarray(sample_action(mu, log_std, k3)[0]), np.asarray(act))
    assert not np.allclose(np.asarray(sample_action(mu, log_std, k1)[0]), np.asarray(act))
    # reparametrisation: da/dmu = 1 - tanh(x)^2 = 1 - a^2, gradients reach mu and log_std through the sample
    g_mu = jax.grad(lambda m: jnp.sum(sample_action(m, log_std, k3)[0]))(mu)
    np.testing.assert_allclose(np.asarray(g_mu), 1 - np.asarray(act) ** 2, rtol=1e-5, atol=1e-6)
    g_ls = jax.grad(lambda ls: jnp.sum(sample_action(mu, ls, k3)[0]))(log_std)
    assert np.all(np.isfinite(np.asarray(g_ls))) and np.any(np.asarray(g_ls) != 0)
    g_lp = jax.grad(lambda m: jnp.sum(sample_action(m, log_std, k3)[1]))(mu)
    assert np.all(np.isfinite(np.asarray(g_lp))) and np.any(np.asarray(g_lp) != 0)


def test_sample_action_distribution():
    # x = atanh(a) is N(mu, sigma^2); extreme log_std keeps actions strictly inside (-1, 1) in float32
    mu = jnp.array([[0.3, -1.0]] * 20000)
    log_std = jnp.array([[-1.0, 0.0]] * 20000)
    act, logp = sample_action(mu, log_std, jax.random.PRNGKey(0))
    x = np.arctanh(np.clip(np.asarray(act, np.float64), -1 + 1e-7, 1 - 1e-7))
    np.testing.assert_allclose(x.mean(0), [0.3, -1.0], atol=0.03)
    np.testing.assert_allclose(x.std(0), np.exp([-1.0, 0.0]), rtol=0.03)
    a_sat, lp_sat = sample_action(jnp.zeros((1000, 2)), jnp.full((1000, 2), 2.0), jax.random.PRNGKey(1))
    assert np.all(np.abs(np.asarray(a_sat)) <= 1) and np.all(np.isfinite(np.asarray(lp_sat)))
    

@pytest.mark.parametrize(
    ("xs", "ks", "strides", "padding", "lhs_dilation"),
    [
        ((2, 16, 16, 3), (5, 5, 3, 4), (2, 2), ((2, 2), (2, 2)), (1, 1)),  # alpha's stride-2 convs
        ((2, 7, 9, 3), (5, 5, 3, 4), (2, 2), ((2, 2), (2, 2)), (1, 1)),  # odd sizes
        ((2, 8, 8, 3), (5, 5, 3, 4), (1, 1), ((2, 2), (2, 2)), (1, 1)),  # conv5 before the pool
        ((2, 4, 4, 6), (5, 5, 6, 3), (1, 1), ((2, 3), (2, 3)), (2, 2)),  # omega's transposed convs
        ((2, 5, 4, 6), (3, 3, 6, 8), (1, 1), ((1, 1), (1, 1)), (1, 1)),  # the sub-pixel 3x3
        ((1, 9, 9, 2), (3, 3, 2, 2), (3, 2), ((0, 2), (1, 0)), (1, 2)),  # mixed strides, dilation, padding
    ],
)
def test_conv_vjp_equals_lax(xs, ks, strides, padding, lhs_dilation):
    """The hand-written backward (canonical NHWC/HWIO convs; N.conv's CPU path) gives JAX's own gradients."""
    rng = np.random.default_rng(0)
    x, k = randn(rng, xs), randn(rng, ks)

    def ref(x, k):
        return lax.conv_general_dilated(x, k, strides, padding, lhs_dilation=lhs_dilation,
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))

    y0, vjp0 = jax.vjp(ref, x, k)
    y1, vjp1 = jax.vjp(lambda x, k: N.conv_canonical_vjp(x, k, strides, padding, lhs_dilation), x, k)
    g = randn(rng, y0.shape)
    np.testing.assert_allclose(y1, y0, rtol=1e-5, atol=1e-5)
    for a, b in zip(vjp1(g), vjp0(g)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


def test_gradient_convs_are_canonical_inside_a_scan():
    """Inside lax.scan (a training epoch) every convolution of the (phi, omega) gradient reaches XLA in the
    NHWC/HWIO layout its fast CPU path needs (XLA:CPU canonicalises only the entry computation's convs; the
    permuted labels of JAX's transpose rules ran 30x slower there). Not for impl="lax": where a 5x5 kernel is larger
    than its 4x4 input XLA's simplifier swaps the operands back into a non-canonical conv (that impl is not used on
    CPU for those layers)."""
    import re

    for impl in ("auto", "fast"):
        alpha = N.Alpha(out=8, impl=impl)
        omega = N.Omega(out_channels=3, impl=impl)
        x = jnp.zeros((2, 64, 64, 3))
        pa = alpha.init(jax.random.PRNGKey(0), x)
        po = omega.init(jax.random.PRNGKey(1), jnp.zeros((2, 8)))

        def loss(p, x):
            z = alpha.apply(p[0], x)
            return jnp.sum(omega.apply(p[1], z) ** 2)

        def body(p, _):
            g = jax.grad(loss)(p, x)
            return jax.tree.map(lambda a, b: a - 1e-3 * b, p, g), None

        hlo = jax.jit(lambda p: jax.lax.scan(body, p, None, length=2)[0]).lower((pa, po)).compile().as_text()
        labels = set(re.findall(r"dim_labels=([a-z0-9_>-]+)", hlo))
        assert labels and labels <= {"b01f_01io->b01f"}, (impl, labels)
