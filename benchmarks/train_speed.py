"""Training-step time of the shoot-instance network on one CPU thread:
the training recipe (channels-last tensors, the stem and first two encoder
blocks frozen) against the plain one (NCHW, everything trained), and the
recipe with its forward pass under bf16 autocast (``--precision bf16``,
where the CPU has bf16 arithmetic), the same batch, interleaved in the
same run. Needs the ``[train]`` extra.

    python benchmarks/train_speed.py [--steps 8] [--rounds 3]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time


def make(torch, fast: bool):
    from teapluck.vision.learned.net import ShootNet
    from teapluck.vision.learned.train import TrainConfig
    torch.manual_seed(0)
    net = ShootNet(pretrained=False)
    if fast:
        net.freeze(TrainConfig().frozen_blocks)
        net.to(memory_format=torch.channels_last)
    net.train()
    opt = torch.optim.AdamW([p for p in net.parameters() if p.requires_grad], lr=1e-3)
    return net, opt


def step_times(torch, net, opt, fast: bool, steps: int, batch: int, crop: int, bf16: bool = False) -> list[float]:
    from teapluck.vision.learned.train import _loss
    g = torch.Generator().manual_seed(1)
    x = torch.rand(batch, 3, crop, crop, generator=g)
    if fast:
        x = x.contiguous(memory_format=torch.channels_last)
    fg = (torch.rand(batch, crop // 2, crop // 2, generator=g) > 0.8).float()
    dt = torch.rand(batch, crop // 2, crop // 2, generator=g)
    out = []
    for _ in range(steps):
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            pred = net(x)
        loss = _loss(torch, pred.float(), fg, dt)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        out.append(time.perf_counter() - t0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=8, help="timed steps per round and recipe (after 2 warm-up steps)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--crop", type=int, default=320)
    a = ap.parse_args()
    try:
        import torch
    except ImportError:
        print("needs the [train] extra: pip install 'teapluck[train]'", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    recipes = {"plain (NCHW, all trained)": (False, False),
               "training recipe (channels-last, 2 blocks frozen)": (True, False)}
    from teapluck.vision.learned.train import cpu_has_bf16
    if cpu_has_bf16(torch):
        recipes["training recipe, --precision bf16"] = (True, True)
    else:
        print("this CPU has no bf16 arithmetic (AVX-512 BF16 or AMX): bf16 not measured")
    nets = {name: make(torch, fast) for name, (fast, _) in recipes.items()}
    times: dict[str, list[float]] = {name: [] for name in recipes}
    for _ in range(a.rounds):
        for name, (fast, bf16) in recipes.items():
            net, opt = nets[name]
            times[name] += step_times(torch, net, opt, fast, a.steps + 2, a.batch, a.crop, bf16)[2:]
    base = statistics.median(times[next(iter(recipes))])
    print(f"one training step, batch {a.batch} x {a.crop} px, torch {torch.__version__}, one thread, "
          f"median of {a.rounds} x {a.steps}:")
    for name, ts in times.items():
        m = statistics.median(ts)
        print(f"  {name:50s} {m * 1000:7.0f} ms   {base / m:4.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
