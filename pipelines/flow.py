"""Flow matching: linear path, velocity prediction, Euler sampler with classifier-free guidance.

Path: ``x_t = (1 - t) x_0 + t * eps`` for data ``x_0`` and noise ``eps``; the model
predicts ``v = eps - x_0``. Sampling integrates ``dx/dt = v`` from t = 1 (noise) to 0.
"""

from collections.abc import Callable

import torch


def flow_loss(model_fn: Callable, x0: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Mean squared velocity error. ``model_fn(x_t (B, ...), t (B,)) -> v``; x0 (B, ...)."""
    b = x0.shape[0]
    t = torch.sigmoid(torch.randn(b, generator=generator))          # logit-normal timesteps
    eps = torch.randn(x0.shape, generator=generator)
    tt = t.view(b, *([1] * (x0.dim() - 1)))
    xt = (1 - tt) * x0 + tt * eps
    return torch.mean((model_fn(xt, t) - (eps - x0)) ** 2)


@torch.no_grad()
def sample_euler(model_fn: Callable, noise: torch.Tensor, steps: int = 25, guidance: float = 1.0,
                 uncond_fn: Callable | None = None) -> torch.Tensor:
    """Integrate from ``noise`` (t = 1) to t = 0 in ``steps`` Euler steps.

    With ``uncond_fn`` and ``guidance != 1``: ``v = v_u + guidance * (v_c - v_u)``.
    """
    x = noise
    ts = torch.linspace(1.0, 0.0, steps + 1)
    for i in range(steps):
        t = torch.full((x.shape[0],), float(ts[i]))
        v = model_fn(x, t)
        if uncond_fn is not None and guidance != 1.0:
            vu = uncond_fn(x, t)
            v = vu + guidance * (v - vu)
        x = x + (ts[i + 1] - ts[i]) * v
    return x
