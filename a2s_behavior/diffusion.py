"""The diffusion process: noise schedule, ε-prediction loss, classifier-free guidance, sampling.

``model`` is any callable ``model(x_t, t, drop=..., **kwargs) -> ε`` (the denoisers of
``a2s_behavior.nets``): ``drop`` [B] bool marks the rows that see the null condition instead of
theirs. Tensors in ``**kwargs`` (cond, control) have the batch as their first dimension.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def _cosine_alphas_cumprod(steps: int, terminal_signal: float, s: float = 0.008) -> Tensor:
    """ᾱ(t) = cos²θ(t) / cos²θ(0) at t = 1 … T, θ going linearly from s / (1 + s) · π / 2 (Nichol &
    Dhariwal's offset) to the angle where √ᾱ = ``terminal_signal`` (instead of to π / 2)."""
    th0 = s / (1 + s) * math.pi / 2
    th1 = math.acos(terminal_signal * math.cos(th0))
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    f = torch.cos(th0 + t * (th1 - th0)) ** 2
    return f[1:] / f[0]


class Diffusion:
    """A discrete diffusion of ``steps`` steps; t = 0 is the least noisy.

    ``schedule``: "cosine" (ᾱ follows a squared cosine), or "linear" (β from 1e-4 to 0.02 for 1000
    steps, scaled by 1000 / steps). The cosine schedule ends at √ᾱ_T = ``terminal_signal`` rather
    than 0: with ε-prediction, x0 = (x_t − √(1 − ᾱ) ε) / √ᾱ multiplies the model's error by 1 / √ᾱ,
    and Nichol's schedule (β capped at 0.999, √ᾱ_T ≈ 0.001 at 50 steps) makes the first DDIM steps
    diverge; at 0.03 the sampler starts from N(0, I) where x_T really is 0.03 x0 + 0.9995 ε.
    """

    def __init__(self, steps: int = 50, schedule: str = "cosine", terminal_signal: float = 0.03):
        if schedule == "cosine":
            ac = _cosine_alphas_cumprod(steps, terminal_signal)
        elif schedule == "linear":
            scale = 1000.0 / steps
            betas = torch.linspace(1e-4 * scale, 0.02 * scale, steps, dtype=torch.float64).clamp(max=0.999)
            ac = torch.cumprod(1 - betas, dim=0)
        else:
            raise ValueError(f"unknown schedule {schedule!r} (cosine or linear)")
        betas = 1 - ac / torch.cat([torch.ones(1, dtype=ac.dtype), ac[:-1]])
        self.steps = steps
        self.schedule = schedule
        self._ac64 = ac
        self.betas = betas.float()
        self.alphas_cumprod = ac.float()

    def _at(self, values: Tensor, t: Tensor, like: Tensor) -> Tensor:
        return values.to(like.device, like.dtype)[t].view(-1, *([1] * (like.dim() - 1)))

    def q_sample(self, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """x_t = √ᾱ_t x0 + √(1 − ᾱ_t) ε."""
        ac = self._at(self.alphas_cumprod, t, x0)
        return ac.sqrt() * x0 + (1 - ac).sqrt() * noise

    def loss(self, model, x0: Tensor, t: Tensor | None = None, noise: Tensor | None = None,
             drop_prob: float = 0.1, **kwargs) -> Tensor:
        """ε-prediction MSE; t uniform in [0, steps), each row's condition dropped with ``drop_prob``."""
        b = x0.shape[0]
        if t is None:
            t = torch.randint(0, self.steps, (b,), device=x0.device)
        if noise is None:
            noise = torch.randn_like(x0)
        drop = torch.rand(b, device=x0.device) < drop_prob
        return F.mse_loss(model(self.q_sample(x0, t, noise), t, drop=drop, **kwargs), noise)

    @staticmethod
    def eps(model, x_t: Tensor, t: Tensor | int, guidance: float, **kwargs) -> Tensor:
        """Classifier-free guidance: ε_uncond + s (ε_cond − ε_uncond). s = 1 and s = 0 run the
        conditional or the unconditional model alone; otherwise both in one batch."""
        b = x_t.shape[0]
        if not torch.is_tensor(t):
            t = torch.full((b,), int(t), dtype=torch.long, device=x_t.device)
        if guidance == 1.0 or guidance == 0.0:
            drop = torch.full((b,), guidance == 0.0, dtype=torch.bool, device=x_t.device)
            return model(x_t, t, drop=drop, **kwargs)
        doubled = {k: torch.cat([v, v]) if torch.is_tensor(v) else v for k, v in kwargs.items()}
        drop = torch.arange(2 * b, device=x_t.device) >= b
        e_cond, e_uncond = model(torch.cat([x_t, x_t]), torch.cat([t, t]), drop=drop, **doubled).chunk(2)
        return e_uncond + guidance * (e_cond - e_uncond)

    def ddim_timesteps(self, ddim_steps: int) -> list[int]:
        """``ddim_steps`` distinct steps evenly spaced over [0, steps − 1], from the noisiest down."""
        n = max(1, min(ddim_steps, self.steps))
        return torch.linspace(self.steps - 1, 0, n, dtype=torch.float64).round().long().tolist()

    @torch.no_grad()
    def sample(self, model, shape, guidance: float = 1.0, method: str = "ddpm", ddim_steps: int = 10,
               eta: float = 0.0, generator: torch.Generator | None = None, clip: float | None = None,
               device: torch.device | str | None = None, **kwargs) -> Tensor:
        """x0 of ``shape`` by ancestral DDPM over all steps, or DDIM over ``ddim_steps`` steps
        (deterministic when eta = 0). ``clip`` bounds the predicted x0 to [−clip, clip]. The noise
        comes from ``generator`` when given; ``device`` defaults to that of the first tensor in
        ``kwargs``, else of the model's parameters, else the CPU."""
        device = device or _device(model, kwargs)
        x = torch.randn(tuple(shape), generator=generator, device=device)
        b = x.shape[0]
        if method not in ("ddpm", "ddim"):
            raise ValueError(f"unknown method {method!r} (ddpm or ddim)")
        ts = list(range(self.steps - 1, -1, -1)) if method == "ddpm" else self.ddim_timesteps(ddim_steps)
        prev = ts[1:] + [-1]  # -1: x0 itself (ᾱ = 1)
        ac = self._ac64.tolist()
        for t, tp in zip(ts, prev):
            a, a_prev = ac[t], (ac[tp] if tp >= 0 else 1.0)
            e = self.eps(model, x, torch.full((b,), t, dtype=torch.long, device=device), guidance, **kwargs)
            x0 = (x - math.sqrt(1 - a) * e) / math.sqrt(a)
            if clip is not None:
                x0 = x0.clamp(-clip, clip)
                e = (x - math.sqrt(a) * x0) / math.sqrt(1 - a)
            if method == "ddpm":
                # posterior q(x_{t-1} | x_t, x0) with β_t = 1 − ᾱ_t / ᾱ_{t−1}
                beta = 1 - a / a_prev
                mean = (beta * math.sqrt(a_prev) * x0 + (1 - a_prev) * math.sqrt(1 - beta) * x) / (1 - a)
                sigma = math.sqrt(beta * (1 - a_prev) / (1 - a))
            else:
                sigma = eta * math.sqrt((1 - a_prev) / (1 - a) * (1 - a / a_prev))
                mean = math.sqrt(a_prev) * x0 + math.sqrt(max(1 - a_prev - sigma ** 2, 0.0)) * e
            if tp >= 0 and sigma > 0:
                mean = mean + sigma * torch.randn(x.shape, generator=generator, device=device)
            x = mean
        return x


def _device(model, kwargs: dict) -> torch.device:
    for v in kwargs.values():
        if torch.is_tensor(v):
            return v.device
    params = getattr(model, "parameters", None)
    if params is not None:
        for p in params():
            return p.device
    return torch.device("cpu")
