"""Tests for the PINN ensemble: batched MLP, physics residual, shard training, resume, store.

Expected values come from analytic flow maps, closed-form residuals, ``torch.func.jvp`` /
finite differences as independent references, or comparisons between two code paths that
must agree (vectorised vs member-by-member training, interrupted vs uninterrupted runs).
Training data are simulator-like: short segments integrated here with a fixed-step RK4 of the
project's ``state_derivative`` under constant forces and moments, so the EoM holds on them.

Units: ft, slug, lbf, s, rad. State order: x y z u v w p q r phi theta psi.
"""

from __future__ import annotations

import json
import math
import pickle
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES
from uam_pinn.models import store
from uam_pinn.models.config import ModelConfig, build_predictor
from uam_pinn.models.ensemble import BatchedMLP, GaussianHead
from uam_pinn.models.options import Activation, DataLoss, PhysicsDerivative, Target
from uam_pinn.models.pinn import Normalisation, PairBatch, StatePredictor, loss_terms
from uam_pinn.physics.eom import RigidBody, state_derivative
from uam_pinn.pipeline import train_config
from uam_pinn.pipeline.params import ParamsError, parse_params
from uam_pinn.training import ensemble as fit
from uam_pinn.training.loop import LOSS_NAMES, TrainConfig, member_indices, train_shard
from uam_pinn.training.pairs import PairData, make_pairs, normalisation_from

REPO_ROOT = Path(__file__).resolve().parents[2]

# Mass properties written out here (not the vehicle's): a Lift+Cruise-sized rigid body.
MASS, IXX, IYY, IZZ, IXZ = 181.789, 13051.7, 16660.8, 24735.1, 1500.0
BODY = RigidBody.from_principal(MASS, IXX, IYY, IZZ, IXZ)
#: Principal axes (Ixz = 0): a spin about body z is torque-free, used by the analytic flow map.
BODY_PRINCIPAL = RigidBody.from_principal(MASS, IXX, IYY, IZZ)
G = 32.174
DT = 0.005
HIDDEN = (16, 16)

X, Y, Z, U, V, W, P, Q, R, PHI, THETA, PSI = range(12)


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    """Tiny networks are fastest on one thread, and the 2-core box is shared."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------

def rk4(state: torch.Tensor, fm: torch.Tensor, body: RigidBody, h: float, n: int = 4
        ) -> torch.Tensor:
    """Fixed-step RK4 of the EoM over h with constant forces/moments (written here)."""
    dt = h / n
    for _ in range(n):
        k1 = state_derivative(state, fm, body)
        k2 = state_derivative(state + 0.5 * dt * k1, fm, body)
        k3 = state_derivative(state + 0.5 * dt * k2, fm, body)
        k4 = state_derivative(state + dt * k3, fm, body)
        state = state + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return state


STATE_SCALE = torch.tensor([200.0, 200.0, 100.0, 60.0, 8.0, 8.0, 0.3, 0.3, 0.3, 0.3, 0.25, 2.0],
                           dtype=torch.float64)
FM_SCALE = torch.tensor([800.0, 500.0, 3000.0, 2000.0, 3000.0, 2000.0], dtype=torch.float64)


def random_states(n: int, gen: torch.Generator) -> torch.Tensor:
    return (torch.rand(n, 12, generator=gen, dtype=torch.float64) * 2 - 1) * STATE_SCALE


def segments_frame(n_segments: int, length: int, seed: int, body: RigidBody = BODY
                   ) -> pd.DataFrame:
    """Simulator-like processed split: per segment a random start and constant forces,
    integrated with RK4 at DT; recorded derivative = EoM at each sample."""
    gen = torch.Generator().manual_seed(seed)
    s = random_states(n_segments, gen)
    fm = (torch.rand(n_segments, 6, generator=gen, dtype=torch.float64) * 2 - 1) * FM_SCALE
    rows = []
    for _ in range(length):
        rows.append((s, state_derivative(s, fm, body), fm))
        s = rk4(s, fm, body, DT)
    states = torch.stack([r[0] for r in rows], 1).reshape(-1, 12).numpy()
    dots = torch.stack([r[1] for r in rows], 1).reshape(-1, 12).numpy()
    fms = torch.stack([r[2] for r in rows], 1).reshape(-1, 6).numpy()
    df = pd.DataFrame(np.concatenate([states, dots, fms], 1),
                      columns=list(STATES + STATE_DOTS + FORCES_MOMENTS))
    df.insert(0, "segment_id", np.repeat(np.arange(n_segments), length))
    return df


def scaler_of(df: pd.DataFrame) -> dict:
    """A ``scaler.json``-like dict fitted on ``df`` (min/max of states, std of derivatives)."""
    return {"columns": {s: {"min": float(df[s].min()), "max": float(df[s].max())} for s in STATES},
            "derivative_std": {d: float(df[d].std()) for d in STATE_DOTS}}


def sim_data(n_segments: int = 8, length: int = 33, seed: int = 0
             ) -> tuple[PairData, Normalisation]:
    df = segments_frame(n_segments, length, seed)
    pairs = make_pairs(df, 1, 1)
    return pairs, normalisation_from(scaler_of(df), pairs)


def weights_of(predictor: StatePredictor) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in predictor.head.body.state_dict().items()}


def max_weight_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) for k in a)


def cat_members(*parts: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


def tiny_predictor(member_ids, target=Target.delta, activation=Activation.tanh,
                   hidden=HIDDEN, dtype=torch.float64, seed=7) -> StatePredictor:
    gen = torch.Generator().manual_seed(123)
    norm = Normalisation(
        centre=(torch.rand(12, generator=gen, dtype=torch.float64) - 0.5) * 20,
        half_range=STATE_SCALE.clone(),
        delta_std=STATE_SCALE * 0.01 + 0.05 * torch.rand(12, generator=gen, dtype=torch.float64),
        deriv_std=torch.tensor([60.0, 10.0, 10.0, 8.0, 8.0, 20.0, 0.3, 0.3, 0.2, 0.3, 0.3, 0.3],
                               dtype=torch.float64)).to("cpu", dtype)
    body = BatchedMLP(member_ids, 12, hidden, 24, activation, seed, dtype=dtype)
    return StatePredictor(GaussianHead(body, 12), norm, target)


def random_batch(shape: tuple[int, ...], gen: torch.Generator, dtype=torch.float64,
                 body: RigidBody = BODY) -> PairBatch:
    n = int(np.prod(shape))
    s = random_states(n, gen)
    fm_t = (torch.rand(n, 6, generator=gen, dtype=torch.float64) * 2 - 1) * FM_SCALE
    fm_next = fm_t + 0.1 * FM_SCALE * torch.randn(n, 6, generator=gen, dtype=torch.float64)
    sdot = state_derivative(s, fm_t, body)
    s_next = rk4(s, fm_t, body, DT)
    return PairBatch(*(t.reshape(*shape, -1).to(dtype) for t in (s, s_next, sdot, fm_next, fm_t)))


def tiny_model(**kw) -> ModelConfig:
    return ModelConfig(hidden=HIDDEN, **kw)


# --------------------------------------------------------------------------------------------
# 1. the physics residual: forward-mode tangent and gradients
# --------------------------------------------------------------------------------------------

def reference_terms(predictor: StatePredictor, batch: PairBatch, body: RigidBody
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """trans/rot from docs/design.md's formula with ``torch.func.jvp`` on the predictor's forward."""
    s_hat, ds_hat = torch.func.jvp(lambda s: predictor(s)[0], (batch.s_t,), (batch.sdot_t,))
    res = (ds_hat - state_derivative(s_hat, batch.fm_next, body)) / predictor.norm.deriv_std
    return (res[..., 3:6] ** 2).mean(dim=(-2, -1)), (res[..., 6:9] ** 2).mean(dim=(-2, -1))


@pytest.mark.parametrize("activation", list(Activation))
@pytest.mark.parametrize("target", list(Target))
def test_jvp_residual_matches_torch_func_jvp_reference(activation, target) -> None:
    """loss_terms' tangent (written out layer by layer) equals torch.func.jvp of the forward
    pass, for every activation and both output parameterisations (float64, rtol 1e-9: only
    rounding differs)."""
    gen = torch.Generator().manual_seed(1)
    predictor = tiny_predictor([0, 1, 2], target, activation)
    batch = random_batch((3, 10), gen)
    terms = loss_terms(predictor, batch, BODY, 1.0)
    trans, rot = reference_terms(predictor, batch, BODY)
    assert terms["trans"].shape == (3,)
    torch.testing.assert_close(terms["trans"], trans, rtol=1e-9, atol=0.0)
    torch.testing.assert_close(terms["rot"], rot, rtol=1e-9, atol=0.0)
    # total is weighted in one place: data + lam (trans + rot)
    t2 = loss_terms(predictor, batch, BODY, 2.5)
    torch.testing.assert_close(t2["total"], t2["data"] + 2.5 * (trans + rot), rtol=1e-12, atol=0)


def test_jvp_tangent_matches_central_difference() -> None:
    """d s_hat/dt along the recorded derivative equals a central difference of the predictor
    along that direction; recovered from the residual with an EoM-free body (tolerance 1e-6
    relative: O(eps^2) truncation with eps = 1e-4 s, float64)."""
    gen = torch.Generator().manual_seed(2)
    predictor = tiny_predictor([0, 1], Target.absolute, Activation.silu)
    batch = random_batch((2, 8), gen)
    eps = 1e-4
    with torch.no_grad():
        plus = predictor(batch.s_t + eps * batch.sdot_t)[0]
        minus = predictor(batch.s_t - eps * batch.sdot_t)[0]
        s_hat = predictor(batch.s_t)[0]
    fd = (plus - minus) / (2 * eps)
    res = (fd - state_derivative(s_hat, batch.fm_next, BODY)) / predictor.norm.deriv_std
    terms = loss_terms(predictor, batch, BODY, 1.0)
    torch.testing.assert_close(terms["trans"], (res[..., 3:6] ** 2).mean((-2, -1)), rtol=1e-6,
                               atol=0)
    torch.testing.assert_close(terms["rot"], (res[..., 6:9] ** 2).mean((-2, -1)), rtol=1e-6,
                               atol=0)


class _TermsOf(nn.Module):
    """Wraps loss_terms so torch.func.functional_call can swap the predictor's parameters."""

    def __init__(self, predictor: StatePredictor, derivative: PhysicsDerivative) -> None:
        super().__init__()
        self.predictor = predictor
        self.derivative = derivative

    def forward(self, batch: PairBatch) -> torch.Tensor:
        t = loss_terms(self.predictor, batch, BODY, 0.7, DataLoss.nll, self.derivative, DT)
        return torch.stack([t[k] for k in LOSS_NAMES])


@pytest.mark.parametrize("derivative", list(PhysicsDerivative))
@pytest.mark.parametrize("target", list(Target))
def test_gradcheck_loss_terms_wrt_parameters_and_inputs(derivative, target) -> None:
    """Analytic gradients of data/trans/rot/total w.r.t. every network parameter and the
    batch's s_t, s_dot and F(t+h) agree with finite differences (float64, tanh, 12-4-4-24)."""
    gen = torch.Generator().manual_seed(3)
    predictor = tiny_predictor([0, 1], target, Activation.tanh, hidden=(4, 4))
    wrapper = _TermsOf(predictor, derivative)
    names = [f"predictor.{k}" for k, _ in predictor.named_parameters()]
    params = [p.detach().clone().requires_grad_(True) for p in predictor.parameters()]
    batch = random_batch((2, 3), gen)
    # moderate inputs so the finite differences (eps 1e-6) are well conditioned
    s_t = (batch.s_t * 0.5).requires_grad_(True)
    sdot = batch.sdot_t.clone().requires_grad_(True)
    fm_next = batch.fm_next.clone().requires_grad_(True)

    def fn(s_t, sdot, fm_next, *ps):
        b = PairBatch(s_t, batch.s_next, sdot, fm_next, batch.fm_t)
        return torch.func.functional_call(wrapper, dict(zip(names, ps)), (b,)) / scale

    # Terms span 1e2..1e7 (the absolute target's finite-difference residual divides by h);
    # dividing by a constant makes them O(1) so eps-rounding stays below the tolerance.
    scale = 1.0
    with torch.no_grad():
        scale = fn(s_t, sdot, fm_next, *params).abs() + 1e-3

    assert torch.autograd.gradcheck(fn, (s_t, sdot, fm_next, *params), eps=1e-6, atol=1e-5,
                                    rtol=1e-4)


# --------------------------------------------------------------------------------------------
# 2. the residual of an exact flow map vanishes
# --------------------------------------------------------------------------------------------

#: Constant vertical force and yaw moment of the analytic system.
Z_FORCE, N_MOMENT = -1500.0, 900.0


def exact_flow(s: torch.Tensor, h: float, swap_uv: bool = False) -> torch.Tensor:
    """Exact flow map of the EoM on the invariant set p = q = phi = theta = 0 of a body with
    principal axes, under X = Y = L = M = 0, Z = Z_FORCE, N = N_MOMENT (derived by hand):

        r(t) = r + a t, a = N/Izz;  yaw angle turned Th(t) = r t + a t^2 / 2
        (u, v) rotate by -Th (u_dot = r v, v_dot = -r u), psi(t) = psi + Th(t)
        w(t) = w + c t, c = g + Z/m
        NED horizontal velocity is constant, z(t) = z + w t + c t^2 / 2.
    """
    a, c = N_MOMENT / IZZ, G + Z_FORCE / MASS
    x, y, z, u, v, w, p, q, r, phi, theta, psi = s.unbind(-1)
    th = r * h + 0.5 * a * h * h
    u2 = u * torch.cos(th) + v * torch.sin(th)
    v2 = -u * torch.sin(th) + v * torch.cos(th)
    if swap_uv:  # a map that is not a flow map of this system
        u2, v2 = v2, u2
    vn = torch.cos(psi) * u - torch.sin(psi) * v
    ve = torch.sin(psi) * u + torch.cos(psi) * v
    return torch.stack([x + vn * h, y + ve * h, z + w * h + 0.5 * c * h * h, u2, v2, w + c * h,
                        p, q, r + a * h, phi, theta, psi + th], -1)


class MapHead(nn.Module):
    """A head whose mean is a given physical map s -> s_hat, expressed in the predictor's
    target space; its tangent comes from torch.func.jvp (independent of the package's)."""

    def __init__(self, fn, norm: Normalisation, target: Target) -> None:
        super().__init__()
        self.fn, self.norm, self.target = fn, norm, target

    def _mean(self, x: torch.Tensor) -> torch.Tensor:
        s = self.norm.centre + x * self.norm.half_range
        s_hat = self.fn(s)
        if self.target is Target.delta:
            return (s_hat - s) / self.norm.delta_std
        return (s_hat - self.norm.centre) / self.norm.half_range

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self._mean(x)
        return mean, torch.ones_like(mean)

    def forward_with_tangent(self, x, t):
        mean, dmean = torch.func.jvp(self._mean, (x,), (t,))
        return mean, torch.ones_like(mean), dmean


def analytic_batch(n: int, gen: torch.Generator) -> PairBatch:
    s = torch.zeros(n, 12, dtype=torch.float64)
    for i, scale in ((X, 300.0), (Y, 300.0), (Z, 100.0), (U, 120.0), (V, 30.0), (W, 20.0),
                     (R, 0.5), (PSI, 3.0)):
        s[:, i] = (torch.rand(n, generator=gen, dtype=torch.float64) * 2 - 1) * scale
    fm = torch.zeros(n, 6, dtype=torch.float64)
    fm[:, 2], fm[:, 5] = Z_FORCE, N_MOMENT
    sdot = state_derivative(s, fm, BODY_PRINCIPAL)
    return PairBatch(s, exact_flow(s, DT), sdot, fm.clone(), fm.clone())


def map_predictor(fn, target: Target) -> StatePredictor:
    norm = Normalisation(torch.full((12,), 5.0, dtype=torch.float64), STATE_SCALE.clone(),
                         STATE_SCALE * 1e-3,
                         torch.tensor([100.0, 30.0, 20.0, 5.0, 5.0, 5.0, 0.05, 0.05, 0.05, 0.5,
                                       0.5, 0.5], dtype=torch.float64))
    return StatePredictor(MapHead(fn, norm, target), norm, target)


def test_analytic_flow_map_is_the_rk4_solution() -> None:
    """Guard for the test itself: the hand-derived flow map agrees with RK4 of the project's
    EoM (so it really is the flow of ``state_derivative``)."""
    gen = torch.Generator().manual_seed(4)
    b = analytic_batch(64, gen)
    torch.testing.assert_close(b.s_next, rk4(b.s_t, b.fm_t, BODY_PRINCIPAL, DT, 8),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("target", list(Target))
def test_jvp_residual_vanishes_for_exact_flow_map(target) -> None:
    """With s_dot(t) = EoM(s_t, F_t), the residual of the exact flow map is ~0 on u,v,w and
    p,q,r (mean square < 1e-18 in normalised units, i.e. float64 rounding of ~100 ft/s values);
    the data term sees a zero error; a map that is not a flow map (u, v swapped) is far off."""
    gen = torch.Generator().manual_seed(5)
    batch = analytic_batch(128, gen)
    assert batch.sdot_t[:, R].abs().max() > 0.01 and batch.sdot_t[:, V].abs().max() > 1.0
    exact = loss_terms(map_predictor(lambda s: exact_flow(s, DT), target), batch,
                       BODY_PRINCIPAL, 1.0, DataLoss.mse)
    assert float(exact["trans"]) < 1e-18
    assert float(exact["rot"]) < 1e-18
    assert float(exact["data"]) < 1e-18
    wrong = loss_terms(map_predictor(lambda s: exact_flow(s, DT, swap_uv=True), target), batch,
                       BODY_PRINCIPAL, 1.0, DataLoss.mse)
    assert float(wrong["trans"]) > 1.0
    # Finite-difference ablation: second-order accurate, so O(h^2)-small but not zero.
    fd = loss_terms(map_predictor(lambda s: exact_flow(s, DT), target), batch, BODY_PRINCIPAL,
                    1.0, DataLoss.mse, PhysicsDerivative.finite_difference, DT)
    assert float(fd["trans"]) < 1e-6 and float(fd["rot"]) < 1e-12


@pytest.mark.parametrize("target", list(Target))
def test_persistence_residual_is_the_force_change(target) -> None:
    """For the identity map s_hat = s_t the jvp residual is EoM(s_t, F_t) - EoM(s_t, F_{t+h})
    = (dF/m, I^-1 dM) / deriv_std exactly, whatever the state: this checks physical units,
    the F(t+h) used by the EoM and the per-derivative scaling (rtol 1e-10).

    Consequence (see report): with F(t+h) = F(t) persistence has zero jvp residual, so the
    physics term cannot tell the horizon h apart from h = 0."""
    gen = torch.Generator().manual_seed(6)
    batch = random_batch((64,), gen)
    pred = map_predictor(lambda s: s, target)
    terms = loss_terms(pred, batch, BODY, 1.0)
    dfm = (batch.fm_t - batch.fm_next).numpy()
    inertia = np.array([[IXX, 0.0, -IXZ], [0.0, IYY, 0.0], [-IXZ, 0.0, IZZ]])
    d_acc = dfm[:, :3] / MASS
    d_ang = np.linalg.solve(inertia, dfm[:, 3:].T).T
    std = pred.norm.deriv_std.numpy()
    np.testing.assert_allclose(float(terms["trans"]), np.mean((d_acc / std[3:6]) ** 2),
                               rtol=1e-10)
    np.testing.assert_allclose(float(terms["rot"]), np.mean((d_ang / std[6:9]) ** 2), rtol=1e-10)
    same_f = batch._replace(fm_next=batch.fm_t)
    t0 = loss_terms(pred, same_f, BODY, 1.0)
    assert float(t0["trans"]) < 1e-20 and float(t0["rot"]) < 1e-20


# --------------------------------------------------------------------------------------------
# 3. vectorised training = member-by-member training, whatever the sharding
# --------------------------------------------------------------------------------------------

def test_member_init_depends_only_on_global_id() -> None:
    """Member i's initial weights are the same in any shard; members differ; nn.Linear's
    U(-1/sqrt(fan_in), 1/sqrt(fan_in)) bounds hold."""
    whole = BatchedMLP([0, 1, 2, 3], 12, HIDDEN, 24, seed=11)
    part = BatchedMLP([2, 3], 12, HIDDEN, 24, seed=11)
    alone = BatchedMLP([3], 12, HIDDEN, 24, seed=11)
    shifted = BatchedMLP([0], 12, HIDDEN, 24, seed=14)  # seed + member is the member's seed
    for w_all, w_part, w_one, w_shift in zip(whole.weights, part.weights, alone.weights,
                                             shifted.weights):
        assert torch.equal(w_all[2:], w_part)
        assert torch.equal(w_all[3:], w_one)
        assert torch.equal(w_shift[0], w_all[3])
        assert not torch.equal(w_all[0], w_all[1])
        bound = 1 / math.sqrt(w_all.shape[1])
        top = float(w_all.detach().abs().max())
        assert 0.8 * bound < top <= bound
    x = torch.randn(5, 12)
    torch.testing.assert_close(whole(x)[2:], part(x), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("bootstrap", [False, True])
def test_member_indices_do_not_depend_on_grouping(bootstrap) -> None:
    df = segments_frame(5, 9, seed=8)
    pairs = make_pairs(df, 1, 1)
    cfg = TrainConfig(bootstrap=bootstrap, seed=5)
    whole = member_indices(pairs, [0, 1, 2, 3], cfg, 3, 5)
    assert torch.equal(whole[2:], member_indices(pairs, [2, 3], cfg, 3, 5))
    assert not torch.equal(whole[0], whole[1])
    assert not torch.equal(whole[0], member_indices(pairs, [0], cfg, 4, 5)[0])  # per epoch
    for row in whole:
        if bootstrap:  # whole training segments, drawn with replacement
            assert len(row) == len(pairs)
        else:
            assert torch.equal(row.sort().values, torch.arange(len(pairs)))


@pytest.mark.parametrize("bootstrap,derivative", [(False, "jvp"), (True, "finite_difference")])
def test_vectorised_training_equals_member_by_member(bootstrap, derivative) -> None:
    """train_shard([0..3]) vs four train_shard([i]) and vs train_shard([0,1]) +
    train_shard([2,3]): same final weights and loss histories.

    Tolerance 1e-6 absolute on float32 weights of size ~0.1-1: the losses of different
    members never mix (Adam is element-wise, the loss is a sum over members), so only the
    batched-matmul kernel may round differently for a different number of members; bitwise
    equality is what this machine gives."""
    pairs, norm = sim_data()
    cfg = TrainConfig(epochs=3, lr=0.01, batch_size=48, lam=1.0, bootstrap=bootstrap,
                      derivative=derivative, seed=3)
    model = tiny_model()
    whole, hist = train_shard([0, 1, 2, 3], pairs, norm, BODY, model, cfg)
    singles = [train_shard([i], pairs, norm, BODY, model, cfg) for i in range(4)]
    halves = [train_shard(ids, pairs, norm, BODY, model, cfg) for ids in ([0, 1], [2, 3])]
    w_whole = weights_of(whole)
    w_single = cat_members(*(weights_of(p) for p, _ in singles))
    w_halves = cat_members(*(weights_of(p) for p, _ in halves))
    assert max_weight_diff(w_whole, w_single) <= 1e-6
    assert max_weight_diff(w_whole, w_halves) <= 1e-6
    np.testing.assert_allclose(hist, np.concatenate([h for _, h in singles], 1), rtol=1e-5,
                               atol=1e-7)
    np.testing.assert_allclose(hist, np.concatenate([h for _, h in halves], 1), rtol=1e-5,
                               atol=1e-7)
    # training moved the weights far beyond the tolerance, and members differ
    init = weights_of(build_predictor([0, 1, 2, 3], model, norm, cfg.seed))
    assert max_weight_diff(w_whole, init) > 1e-3
    assert float((w_whole["weights.0"][0] - w_whole["weights.0"][1]).abs().max()) > 1e-2


# --------------------------------------------------------------------------------------------
# 4. learning: the loss falls, the variance head learns the noise, lambda = 0 is physics-free
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("target", list(Target))
def test_training_reduces_loss(target) -> None:
    """20 epochs on simulator-like pairs: every member's total and data losses fall by > 0.2
    (NLL, normalised units). Delta target: the mean's squared error at least halves (it falls
    ~20x here). Absolute target: the physics residual of an untrained net is O(1) and must at
    least halve (it falls ~50x); its mean error is not required to fall, since with lambda = 1
    the physics term dominates the first epochs."""
    pairs, norm = sim_data(n_segments=8, length=33, seed=9)
    cfg = TrainConfig(epochs=20, lr=0.01, batch_size=64, lam=1.0, seed=1)
    model = tiny_model(target=target.value)
    init = build_predictor([0, 1], model, norm, cfg.seed)
    trained, hist = train_shard([0, 1], pairs, norm, BODY, model, cfg)
    assert hist.shape == (21, 2, 4)
    k = {n: i for i, n in enumerate(LOSS_NAMES)}

    def mse(p):
        with torch.no_grad():
            mean_n, _ = p.normalised(pairs.s_t)
        return ((mean_n - p.target_normalised(pairs.s_t, pairs.s_next)) ** 2).mean(dim=(1, 2))

    if target is Target.delta:
        assert torch.all(mse(trained) < 0.5 * mse(init))
    assert np.all(hist[-1, :, k["total"]] < hist[0, :, k["total"]] - 0.2)
    assert np.all(hist[-1, :, k["data"]] < hist[0, :, k["data"]] - 0.2)
    if target is Target.absolute:
        phys = hist[:, :, k["trans"]] + hist[:, :, k["rot"]]
        assert np.all(phys[-1] < 0.5 * phys[0])


def test_variance_head_recovers_known_noise_level() -> None:
    """Targets = f(x) + N(0, sigma^2) in normalised target units, sigma = 0.3, lambda = 0, NLL:
    the predicted variance averaged over samples lies within 0.5x..2x of sigma^2 for every
    member and every component (seeds 10..15 give 0.92x..1.16x; tanh, because a dead ReLU
    unit can leave one component's mean unfitted and its misfit inflates that variance). The
    untrained head predicts ~softplus(0) ~ 0.7 ~ 7.7 sigma^2, so this fails if it does not
    learn."""
    sigma, n = 0.3, 1024
    gen = torch.Generator().manual_seed(10)
    x = torch.rand(n, 12, generator=gen) * 2 - 1
    centre = torch.linspace(-50.0, 50.0, 12)
    half = torch.linspace(1.0, 20.0, 12)
    dstd = torch.linspace(0.1, 2.0, 12)
    s_t = centre + half * x
    f = 0.8 * torch.roll(x, 1, dims=1) - 0.3
    y = f + sigma * torch.randn(n, 12, generator=gen)
    pairs = PairData(s_t, s_t + dstd * y, torch.randn(n, 12, generator=gen),
                     torch.randn(n, 6, generator=gen), torch.randn(n, 6, generator=gen),
                     torch.arange(n) // 64)
    norm = Normalisation(centre, half, dstd, torch.ones(12))
    cfg = TrainConfig(epochs=30, lr=0.01, batch_size=128, lam=0.0, seed=2)
    model = tiny_model(activation="tanh")
    predictor, _ = train_shard([0, 1], pairs, norm, BODY, model, cfg)
    with torch.no_grad():
        _, var_n = predictor.normalised(s_t)
        _, var_phys = predictor(s_t)
    ratio = var_n.mean(dim=1) / sigma ** 2  # (M, 12)
    assert torch.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # physical variance = normalised variance x delta_std^2
    torch.testing.assert_close(var_phys, var_n * dstd ** 2)


def test_lambda_zero_gradients_are_the_data_gradients() -> None:
    gen = torch.Generator().manual_seed(11)
    predictor = tiny_predictor([0, 1], Target.delta, Activation.relu)
    batch = random_batch((2, 16), gen)
    params = list(predictor.parameters())

    def grads(lam, key):
        t = loss_terms(predictor, batch, BODY, lam)
        return torch.autograd.grad(t[key].sum(), params, allow_unused=True), t

    g_total, t0 = grads(0.0, "total")
    g_data, _ = grads(0.0, "data")
    for a, b in zip(g_total, g_data):
        assert torch.equal(a, b)
    # still reported for monitoring, but not differentiable
    assert float(t0["trans"].min()) > 0 and not t0["trans"].requires_grad
    g_phys, _ = grads(1.0, "total")
    assert max(float((a - b).abs().max()) for a, b in zip(g_phys, g_data)) > 1e-8


def test_lambda_zero_training_does_not_depend_on_forces() -> None:
    """With lambda = 0, replacing F(t), F(t+h) and s_dot by other values leaves the trained
    weights bit-identical (and the data history); with lambda = 1 they change."""
    pairs, norm = sim_data(n_segments=4, length=25, seed=12)
    gen = torch.Generator().manual_seed(13)
    other = PairData(pairs.s_t, pairs.s_next, 5 * torch.randn(pairs.sdot_t.shape, generator=gen),
                     1e3 * torch.randn(pairs.fm_next.shape, generator=gen),
                     1e3 * torch.randn(pairs.fm_t.shape, generator=gen), pairs.segment)
    model = tiny_model(target="absolute")
    for lam, same in ((0.0, True), (1.0, False)):
        cfg = TrainConfig(epochs=2, lr=0.01, batch_size=32, lam=lam, seed=4)
        a, ha = train_shard([0, 1], pairs, norm, BODY, model, cfg)
        b, hb = train_shard([0, 1], other, norm, BODY, model, cfg)
        equal = all(torch.equal(x, y) for x, y in zip(weights_of(a).values(),
                                                      weights_of(b).values()))
        assert equal is same
        if same:
            np.testing.assert_array_equal(ha[:, :, 0], hb[:, :, 0])
            np.testing.assert_array_equal(ha[:, :, 3], hb[:, :, 3])


# --------------------------------------------------------------------------------------------
# 5. checkpoint and resume
# --------------------------------------------------------------------------------------------

class Killed(RuntimeError):
    pass


def killer(after: int):
    count = {"n": 0}

    def progress(step: int) -> None:
        count["n"] += step
        if count["n"] >= after:
            raise Killed(f"killed after epoch {count['n']}")

    return progress, count


def test_resume_after_kill_gives_identical_weights(tmp_path: Path) -> None:
    pairs, norm = sim_data(n_segments=4, length=25, seed=14)
    model = tiny_model()
    cfg = TrainConfig(epochs=4, lr=0.01, batch_size=32, lam=1.0, seed=6)
    ids = [1, 2]
    ref, ref_hist = train_shard(ids, pairs, norm, BODY, model, cfg)
    ckpt = tmp_path / "shard.ckpt"
    progress, _ = killer(2)
    with pytest.raises(Killed):
        train_shard(ids, pairs, norm, BODY, model, cfg, checkpoint=ckpt, progress=progress)
    state = torch.load(ckpt, weights_only=True)
    assert int(state["epoch"]) == 2
    counter = {"n": 0}
    resumed, hist = train_shard(ids, pairs, norm, BODY, model, cfg, checkpoint=ckpt,
                                progress=lambda k: counter.__setitem__("n", counter["n"] + k))
    assert counter["n"] == 2  # only the remaining epochs ran
    for k, v in weights_of(ref).items():
        assert torch.equal(weights_of(resumed)[k], v), k
    np.testing.assert_array_equal(hist, ref_hist)
    # an uninterrupted run with a checkpoint ends the same as one without
    full, _ = train_shard(ids, pairs, norm, BODY, model, cfg, checkpoint=tmp_path / "b.ckpt")
    assert max_weight_diff(weights_of(full), weights_of(ref)) == 0.0
    # and a finished checkpoint returns the finished model without training again
    again, _ = train_shard(ids, pairs, norm, BODY, model, cfg, checkpoint=ckpt,
                           progress=progress)
    assert max_weight_diff(weights_of(again), weights_of(ref)) == 0.0
    # interrupted after the optimiser state mattered: restarting from scratch would differ
    weights_2 = weights_of(build_predictor(ids, model, norm, cfg.seed))
    assert max_weight_diff(weights_2, weights_of(ref)) > 1e-3


@pytest.mark.parametrize("change", [{"ids": [1, 3]}, {"ids": [1]}, {"epochs": 5}])
def test_checkpoint_from_other_configuration_is_refused(tmp_path: Path, change) -> None:
    pairs, norm = sim_data(n_segments=3, length=12, seed=15)
    model = tiny_model()
    cfg = TrainConfig(epochs=2, lr=0.01, batch_size=64, seed=6)
    ckpt = tmp_path / "shard.ckpt"
    train_shard([1, 2], pairs, norm, BODY, model, cfg, checkpoint=ckpt)
    ids = change.get("ids", [1, 2])
    cfg2 = TrainConfig(epochs=change.get("epochs", 2), lr=0.01, batch_size=64, seed=6)
    with pytest.raises(ValueError, match="shard.ckpt"):
        train_shard(ids, pairs, norm, BODY, model, cfg2, checkpoint=ckpt)


# --------------------------------------------------------------------------------------------
# 6. ensemble files
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def saved_ensemble(tmp_path_factory):
    """Two trained shards of two members each, saved with their config."""
    directory = tmp_path_factory.mktemp("ensemble")
    pairs, norm = sim_data(n_segments=4, length=17, seed=16)
    model = tiny_model()
    cfg = TrainConfig(epochs=2, lr=0.02, batch_size=32, seed=21)
    shards = [[0, 1], [2, 3]]
    predictors = []
    for k, ids in enumerate(shards):
        predictor, _ = train_shard(ids, pairs, norm, BODY, model, cfg)
        store.save_shard(directory, k, predictor)
        predictors.append(predictor)
    store.save_config(directory, model, norm, 4, shards, cfg.seed, "0" * 64, {"lambda": 1.0})
    return directory, predictors, pairs, model, norm, cfg


def copy_ensemble(src: Path, dest: Path) -> Path:
    dest.mkdir()
    for f in src.iterdir():
        (dest / f.name).write_bytes(f.read_bytes())
    return dest


def test_store_round_trip_reproduces_predictions(saved_ensemble, monkeypatch) -> None:
    """load_ensemble rebuilds all members in id order; predictions match the trained shards
    (rtol 1e-6: the same float32 weights, only a different member count in the matmul);
    nothing is unpickled (pickle/torch.load are disabled during the load)."""
    directory, predictors, pairs, model, norm, cfg = saved_ensemble

    def refuse(*a, **k):
        raise AssertionError("load_ensemble must not unpickle")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(torch, "load", refuse)
    loaded, config = store.load_ensemble(directory)
    monkeypatch.undo()
    assert loaded.head.body.member_ids == (0, 1, 2, 3)
    assert loaded.target is Target.delta and loaded.head.body.sizes == (12, *HIDDEN, 24)
    assert config["member_seeds"] == [cfg.seed + i for i in range(4)]
    assert config["shards"] == [[0, 1], [2, 3]] and config["lambda"] == 1.0
    for name in ("centre", "half_range", "delta_std", "deriv_std"):
        assert torch.equal(getattr(loaded.norm, name), getattr(norm, name))
    s = pairs.s_t[:40]
    with torch.no_grad():
        mean, var = loaded(s)
        parts = [p(s) for p in predictors]
    torch.testing.assert_close(mean, torch.cat([m for m, _ in parts]), rtol=1e-6, atol=1e-5)
    torch.testing.assert_close(var, torch.cat([v for _, v in parts]), rtol=1e-6, atol=1e-12)
    # the weights are the trained ones, not a re-initialisation from the seeds
    fresh = build_predictor([0, 1, 2, 3], model, norm, cfg.seed)
    assert max_weight_diff(weights_of(loaded), weights_of(fresh)) > 1e-3


def test_shard_files_are_safetensors(saved_ensemble) -> None:
    """The shard format is safetensors (8-byte little-endian header length, JSON header with
    the member ids), not a pickle or a torch zip archive; config.json is plain JSON."""
    directory = saved_ensemble[0]
    for k, ids in enumerate([[0, 1], [2, 3]]):
        raw = store.shard_file(directory, k).read_bytes()
        assert raw[:2] != b"PK" and raw[:1] != b"\x80"
        (n,) = struct.unpack("<Q", raw[:8])
        header = json.loads(raw[8:8 + n])
        assert json.loads(header["__metadata__"]["member_ids"]) == ids
        assert header["weights.0"]["shape"] == [2, 12, HIDDEN[0]]
        assert header["weights.0"]["dtype"] == "F32"
    json.loads((directory / "config.json").read_text())


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _garbage(path: Path) -> None:
    path.write_bytes(b"\x00" * 3 + b"not a safetensors file" * 10)


def _other_width(path: Path) -> None:
    norm = Normalisation(torch.zeros(12), torch.ones(12), torch.ones(12), torch.ones(12))
    other = build_predictor([2, 3], ModelConfig(hidden=(8, 8)), norm, 0)
    store.save_shard(path.parent, 1, other)


def _other_depth(path: Path) -> None:
    norm = Normalisation(torch.zeros(12), torch.ones(12), torch.ones(12), torch.ones(12))
    other = build_predictor([2, 3], ModelConfig(hidden=(16, 16, 16)), norm, 0)
    store.save_shard(path.parent, 1, other)


def _three_members(path: Path) -> None:
    norm = Normalisation(torch.zeros(12), torch.ones(12), torch.ones(12), torch.ones(12))
    store.save_shard(path.parent, 1, build_predictor([2, 3, 4], tiny_model(), norm, 0))


def _missing(path: Path) -> None:
    path.unlink()


@pytest.mark.parametrize("damage", [_truncate, _garbage, _other_width, _other_depth,
                                    _three_members, _missing])
def test_bad_shard_file_raises_naming_it(saved_ensemble, tmp_path: Path, damage) -> None:
    directory = copy_ensemble(saved_ensemble[0], tmp_path / "ens")
    bad = store.shard_file(directory, 1)
    damage(bad)
    with pytest.raises(ValueError, match=str(bad).replace(".", r"\.")):
        store.load_ensemble(directory)


def test_shard_missing_a_tensor_raises(saved_ensemble, tmp_path: Path) -> None:
    directory = copy_ensemble(saved_ensemble[0], tmp_path / "ens")
    bad = store.shard_file(directory, 1)
    tensors = load_file(str(bad))
    del tensors["biases.2"]
    save_file(tensors, str(bad), metadata={"member_ids": json.dumps([2, 3])})
    with pytest.raises(ValueError, match="shard_001"):
        store.load_ensemble(directory)


def test_swapped_shard_files_raise(saved_ensemble, tmp_path: Path) -> None:
    directory = copy_ensemble(saved_ensemble[0], tmp_path / "ens")
    a, b = store.shard_file(directory, 0), store.shard_file(directory, 1)
    raw_a, raw_b = a.read_bytes(), b.read_bytes()
    a.write_bytes(raw_b)
    b.write_bytes(raw_a)
    with pytest.raises(ValueError, match="shard_00"):
        store.load_ensemble(directory)


def test_missing_or_invalid_config_raises(saved_ensemble, tmp_path: Path) -> None:
    directory = copy_ensemble(saved_ensemble[0], tmp_path / "ens")
    (directory / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="config.json"):
        store.load_ensemble(directory)
    (directory / "config.json").unlink()
    with pytest.raises(ValueError, match="config.json"):
        store.load_ensemble(directory)


# --------------------------------------------------------------------------------------------
# 7. parameters of the model/physics/ensemble/train sections
# --------------------------------------------------------------------------------------------

TINY_SIM = {"segment_duration_s": 5.0, "run_duration_s": 12.0}  # 1001-sample segments at 5 ms


@pytest.mark.parametrize("raw,key", [
    ({"ensemble": {"members": 5, "shards": 2}}, "members"),
    ({"ensemble": {"members": 2, "shards": 4}}, "shards"),
    ({"train": {"lr": 0.0}}, "train.lr"),
    ({"train": {"lr": -1e-3}}, "train.lr"),
    ({"train": {"epochs": 0}}, "train.epochs"),
    ({"train": {"epochs": -3}}, "train.epochs"),
    ({"model": {"data_loss": "l1"}}, "model.data_loss"),
    ({"model": {"activation": "sigmoid"}}, "model.activation"),
    ({"model": {"target": "residual"}}, "model.target"),
    ({"physics": {"derivative": "adjoint"}}, "physics.derivative"),
    ({"simulate": TINY_SIM, "model": {"horizon_steps": 1001}}, "model.horizon_steps"),
    ({"simulate": TINY_SIM, "model": {"horizon_steps": 5000}}, "model.horizon_steps"),
])
def test_bad_training_params_raise_one_line_naming_the_key(raw, key) -> None:
    with pytest.raises(ParamsError) as info:
        parse_params(raw)
    msg = str(info.value)
    assert "\n" not in msg
    assert key in msg


def test_good_training_params_parse() -> None:
    p = parse_params({"simulate": TINY_SIM, "model": {"horizon_steps": 1000, "hidden": [16, 16],
                                                      "activation": "tanh"},
                      "ensemble": {"members": 4, "shards": 2},
                      "train": {"lr": 1e-4, "epochs": 1}})
    assert p.ensemble.members == 4 and p.model.horizon_steps == 1000


# --------------------------------------------------------------------------------------------
# 8. pairs and normalisation
# --------------------------------------------------------------------------------------------

def labelled_frame(lengths: dict[int, int], offsets: dict[int, float]) -> pd.DataFrame:
    """Segments whose every value encodes (segment offset, column, sample index):
    state[k, j] = off + 100 j + k, dot = state + 0.5, forces[k, j] = off + 100 j + k + 0.25."""
    parts = []
    for seg, n in lengths.items():
        k = np.arange(n, dtype=float)[:, None]
        off = offsets[seg]
        d = {"segment_id": np.full(n, seg)}
        states = off + 100 * np.arange(12)[None, :] + k
        d.update({s: states[:, j] for j, s in enumerate(STATES)})
        d.update({s: states[:, j] + 0.5 for j, s in enumerate(STATE_DOTS)})
        fm = off + 100 * np.arange(6)[None, :] + k + 0.25
        d.update({s: fm[:, j] for j, s in enumerate(FORCES_MOMENTS)})
        parts.append(pd.DataFrame(d))
    return pd.concat(parts, ignore_index=True)


@pytest.mark.parametrize("horizon,stride", [(1, 1), (3, 1), (2, 4), (5, 3)])
def test_make_pairs_stays_inside_segments(horizon, stride) -> None:
    lengths, offsets = {7: 11, 3: 17}, {7: 10000.0, 3: 20000.0}
    pairs = make_pairs(labelled_frame(lengths, offsets), horizon, stride)
    # segments in id order: 3 -> index 0, 7 -> index 1
    expected_starts = {0: np.arange(0, 17 - horizon, stride), 1: np.arange(0, 11 - horizon, stride)}
    assert len(pairs) == sum(len(v) for v in expected_starts.values())
    col = 100 * np.arange(12)
    for idx, seg in ((0, 3), (1, 7)):
        rows = (pairs.segment == idx).numpy()
        k = expected_starts[idx]
        s_t = pairs.s_t.numpy()[rows]
        np.testing.assert_array_equal(s_t, offsets[seg] + col + k[:, None])
        np.testing.assert_array_equal(pairs.s_next.numpy()[rows], s_t + horizon)
        np.testing.assert_array_equal(pairs.sdot_t.numpy()[rows], s_t + 0.5)
        np.testing.assert_array_equal(pairs.fm_t.numpy()[rows], s_t[:, :6] + 0.25)
        np.testing.assert_array_equal(pairs.fm_next.numpy()[rows], s_t[:, :6] + horizon + 0.25)
    # never a pair whose two ends come from different segments
    assert np.all(np.floor(pairs.s_t.numpy() / 10000) == np.floor(pairs.s_next.numpy() / 10000))
    assert pairs.s_t.dtype == torch.float32 and pairs.segment.dtype == torch.long


def test_make_pairs_n_segments_and_short_segments() -> None:
    df = labelled_frame({5: 9, 2: 6, 9: 8}, {5: 10000.0, 2: 20000.0, 9: 30000.0})
    one = make_pairs(df, 1, 1, n_segments=1)  # the lowest id: 2
    assert len(one) == 5 and torch.all(one.segment == 0)
    assert torch.all(one.s_t[:, 0] // 10000 == 2)
    two = make_pairs(df, 1, 2, n_segments=2)  # ids 2 and 5
    assert set(np.unique(two.s_t[:, 0].numpy() // 10000)) == {1.0, 2.0}
    assert len(two) == len(range(0, 5, 2)) + len(range(0, 8, 2))
    with pytest.raises(ValueError, match="horizon_steps"):
        make_pairs(df, 6, 1)


def test_normalisation_from_scaler_and_pairs() -> None:
    df = segments_frame(4, 21, seed=17)
    pairs = make_pairs(df, 1, 1)
    scaler = scaler_of(df)
    scaler["columns"]["p"] = {"min": 0.25, "max": 0.25}  # a constant column
    norm = normalisation_from(scaler, pairs)
    lo = np.array([scaler["columns"][s]["min"] for s in STATES])
    hi = np.array([scaler["columns"][s]["max"] for s in STATES])
    # float32 statistics: tolerance relative to each column's range
    np.testing.assert_allclose(norm.centre.numpy(), 0.5 * (lo + hi), rtol=0,
                               atol=1e-6 * float(np.max(hi - lo)))
    half = 0.5 * (hi - lo)
    half[P] = 1.0
    np.testing.assert_allclose(norm.half_range.numpy(), half, rtol=1e-6)
    inc = (df.groupby("segment_id")[list(STATES)].diff().dropna()).to_numpy()
    np.testing.assert_allclose(norm.delta_std.numpy(), inc.std(0, ddof=1), rtol=1e-4)
    np.testing.assert_allclose(norm.deriv_std.numpy(),
                               [scaler["derivative_std"][d] for d in STATE_DOTS], rtol=1e-6)


# --------------------------------------------------------------------------------------------
# the stage: sharding of the real entry point
# --------------------------------------------------------------------------------------------

def test_train_ensemble_sharding_does_not_change_the_ensemble(tmp_path: Path) -> None:
    """The stage's 1 x 4 and 2 x 2 layouts give the same ensemble files' predictions."""
    data = tmp_path / "processed"
    data.mkdir()
    df = segments_frame(4, 21, seed=18)
    df.to_parquet(data / "train.parquet")
    (data / "scaler.json").write_text(json.dumps(scaler_of(df)))
    preds = []
    for shards in (1, 2):
        params = parse_params({
            "model": {"hidden": list(HIDDEN)}, "ensemble": {"members": 4, "shards": shards},
            "train": {"epochs": 2, "batch_size": 32, "stride": 2, "n_segments": 4,
                      "device": "cpu", "threads": 1}})
        out = tmp_path / f"out{shards}"
        info = fit.train_ensemble(train_config.pinn_spec(params), data, out, tmp_path / "ckpt")
        assert info["history"].shape == (3, 4, 4) and info["n_pairs"] == 4 * 10
        assert sorted(p.name for p in out.glob("shard_*")) == [
            f"shard_{k:03d}.safetensors" for k in range(shards)]
        predictor, config = store.load_ensemble(out)
        assert config["shards"] == ([[0, 1, 2, 3]] if shards == 1 else [[0, 1], [2, 3]])
        with torch.no_grad():
            preds.append(predictor(torch.tensor(df[list(STATES)].to_numpy()[:20], dtype=torch.float32)))
        with pytest.raises(ValueError, match="--shard"):
            fit.train_ensemble(train_config.pinn_spec(params), data, out, tmp_path / "ckpt", shards)
    torch.testing.assert_close(preds[0], preds[1], rtol=1e-6, atol=1e-5)
