"""Ensemble training benchmarks: vectorised shard vs a loop over separate members.

    python benchmarks/bench_ensemble.py [--tiny]

Both sides train the same architecture (12 -> 128 -> 128 -> 24) with the same PINN loss
(Gaussian NLL + jvp physics residual, lambda = 1) and Adam, batch 256, on the same random
pairs, CPU float32, measured in one run:
- vectorised: one BatchedMLP of M members, one forward/backward/step per batch;
- loop: M separate ``nn.Module`` members (nn.Linear layers), each with its own Adam.
Also: the achieved FLOP rate of the vectorised step (analytic FLOP count of the three matmul
layers: forward, jvp tangent, and backward ~2x forward for each) against this machine's dense
float32 matmul rate measured with a large torch.matmul in the same run. Results replace the
``ensemble`` section of reports/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime as dt_
import platform
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import update_section  # noqa: E402

from uam_pinn.models.ensemble import BatchedMLP, GaussianHead  # noqa: E402
from uam_pinn.models.options import Target  # noqa: E402
from uam_pinn.models.pinn import Normalisation, PairBatch, StatePredictor, loss_terms  # noqa: E402
from uam_pinn.sim.vehicle import LiftCruiseVehicle  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZES = (12, 128, 128, 24)


def _batch(m: int | None, b: int, gen: torch.Generator) -> PairBatch:
    shape = (b,) if m is None else (m, b)
    return PairBatch(*(torch.randn(*shape, k, generator=gen) for k in (12, 12, 12, 6, 6)))


def _norm() -> Normalisation:
    return Normalisation(torch.zeros(12), torch.full((12,), 100.0), torch.ones(12),
                         torch.full((12,), 10.0))


class _SingleHead(nn.Module):
    """One member as plain nn.Linear layers with the same Gaussian head and tangent pass."""

    def __init__(self) -> None:
        super().__init__()
        self.layers = nn.ModuleList([nn.Linear(a, b) for a, b in zip(SIZES[:-1], SIZES[1:])])

    def _run(self, x: torch.Tensor, t: torch.Tensor | None):
        for i, layer in enumerate(self.layers):
            z = layer(x)
            tz = None if t is None else nn.functional.linear(t, layer.weight)
            if i < len(self.layers) - 1:
                mask = (z > 0).to(z.dtype)
                x, t = z * mask, (None if tz is None else tz * mask)
            else:
                x, t = z, tz
        mean, var = x[..., :12], nn.functional.softplus(x[..., 12:]) + 1e-6
        return mean, var, (None if t is None else t[..., :12])

    def forward(self, x: torch.Tensor):
        mean, var, _ = self._run(x, None)
        return mean, var

    def forward_with_tangent(self, x: torch.Tensor, t: torch.Tensor):
        return self._run(x, t)


def bench(members: int, batch: int, steps: int) -> dict:
    body_rb = LiftCruiseVehicle().body
    gen = torch.Generator().manual_seed(0)
    batches_vec = [_batch(members, batch, gen) for _ in range(steps)]
    vec = StatePredictor(GaussianHead(BatchedMLP(range(members), 12, (128, 128), 24), 12),
                         _norm(), Target.delta)
    opt = torch.optim.Adam(vec.parameters(), lr=5e-3)

    def vec_step(b: PairBatch) -> None:
        loss = loss_terms(vec, b, body_rb, 1.0)["total"].sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    vec_step(batches_vec[0])  # warm-up
    t0 = time.perf_counter()
    for b in batches_vec:
        vec_step(b)
    t_vec = time.perf_counter() - t0

    loop = [StatePredictor(_SingleHead(), _norm(), Target.delta)
            for _ in range(members)]
    opts = [torch.optim.Adam(p.parameters(), lr=5e-3) for p in loop]
    t0 = time.perf_counter()
    for b in batches_vec:
        for k, (p, o) in enumerate(zip(loop, opts)):
            member = PairBatch(*(t[k] for t in b))
            loss = loss_terms(p, member, body_rb, 1.0)["total"].sum()
            o.zero_grad(set_to_none=True)
            loss.backward()
            o.step()
    t_loop = time.perf_counter() - t0

    # FLOPs of one vectorised step: 2*in*out per sample per layer for forward, the same for the
    # jvp tangent, and ~2x forward+tangent for the backward pass.
    per_sample = sum(2 * a * b for a, b in zip(SIZES[:-1], SIZES[1:]))
    flops = 3 * 2 * per_sample * members * batch * steps
    n = 2048
    a, bm = torch.randn(n, n), torch.randn(n, n)
    torch.matmul(a, bm)
    t0 = time.perf_counter()
    reps = 5
    for _ in range(reps):
        torch.matmul(a, bm)
    matmul_rate = 2 * n ** 3 * reps / (time.perf_counter() - t0)
    samples = members * batch * steps
    return {"vec": samples / t_vec, "loop": samples / t_loop, "flops": flops / t_vec,
            "matmul": matmul_rate}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "reports/benchmarks.md")
    args = ap.parse_args(argv)
    members, steps = (4, 3) if args.tiny else (50, 20)
    r = bench(members, 256, steps)
    lines = [
        "## Ensemble training (`benchmarks/bench_ensemble.py`)", "",
        f"{dt_.datetime.now().isoformat(timespec='seconds')}, {platform.machine()}, torch "
        f"{torch.__version__}, {torch.get_num_threads()} threads" + (" (tiny run)" if args.tiny else ""),
        "", "| measurement | value |", "|---|---|",
        f"| vectorised shard, {members} members, batch 256, PINN loss | {r['vec']:.0f} member-samples / s |",
        f"| loop over {members} nn.Module members, own Adam each | {r['loop']:.0f} member-samples / s |",
        f"| speed-up (target >= 3x) | {r['vec'] / r['loop']:.1f}x |",
        f"| achieved training FLOP rate (matmul layers) | {r['flops'] / 1e9:.1f} GFLOP/s |",
        f"| dense float32 matmul rate (2048^2) | {r['matmul'] / 1e9:.1f} GFLOP/s |",
        f"| fraction | {r['flops'] / r['matmul']:.1%} |",
    ]
    update_section(args.out, "ensemble", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
