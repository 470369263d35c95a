"""The behaviour networks and the diffusion process: shapes, the zero-initialised control branch,
classifier-free guidance, determinism, the sampler's arithmetic (against the exact ε of a two-point
distribution) and tiny models that must learn (two points; a UNet narrower than its input; a UNet
that must reproduce its control)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from a2s_behavior.diffusion import Diffusion
from a2s_behavior.nets import MLP, ControlUNet1D, GoalDenoiser, SceneEncoder
from a2s_behavior.nets import timestep_embedding as temb

POINTS = torch.tensor([[0.5, 0.0], [-0.5, 0.0]])  # 1 apart


@pytest.fixture(autouse=True)
def _seed():
    # one thread: these models are tiny, and when the cores are shared a 2-thread pool waits on a
    # busy core (up to 100× slower)
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_embedding_mlp_scene_shapes():
    assert temb(torch.arange(4), 16).shape == (4, 16)
    assert temb(torch.tensor([0.5, 3.0]), 7).shape == (2, 7)
    e = temb(torch.arange(50), 32)
    assert not torch.allclose(e[0], e[1])
    assert MLP(10 * 3, 5)(torch.randn(4, 10, 3)).shape == (4, 5)
    scene = SceneEncoder(1, out_dim=64)
    assert scene(torch.rand(2, 1, 64, 64, 8)).shape == (2, 64)
    assert SceneEncoder(3, out_dim=16)(torch.rand(2, 3, 20, 36, 5)).shape == (2, 16)


def test_denoiser_shapes():
    g = GoalDenoiser(3, 10, hidden=32, layers=2)
    t = torch.randint(0, 50, (5,))
    assert g(torch.randn(5, 3), t, torch.randn(5, 10)).shape == (5, 3)
    assert g(torch.randn(5, 3), t, torch.randn(5, 10), drop=torch.rand(5) < 0.5).shape == (5, 3)
    for length in (56, 12, 13):
        plain = ControlUNet1D(6, 10, None, base=16, levels=2)
        assert plain(torch.randn(2, length, 6), t[:2], torch.randn(2, 10)).shape == (2, length, 6)
        with pytest.raises(ValueError):
            plain(torch.randn(2, length, 6), t[:2], torch.randn(2, 10), control=torch.randn(2, length, 3))
        ctrl = ControlUNet1D(6, 10, 3, base=16, levels=2)
        out = ctrl(torch.randn(2, length, 6), t[:2], torch.randn(2, 10), control=torch.randn(2, length, 3),
                   drop=torch.tensor([True, False]))
        assert out.shape == (2, length, 6)
        # a goal vector is broadcast along L
        assert ctrl(torch.randn(2, length, 6), t[:2], torch.randn(2, 10), control=torch.randn(2, 3)).shape \
            == (2, length, 6)


def test_drop_replaces_the_condition():
    for net, x in ((GoalDenoiser(3, 4, hidden=32, layers=2), torch.randn(3, 3)),
                   (ControlUNet1D(3, 4, None, base=16), torch.randn(3, 12, 3))):
        t = torch.tensor([1, 20, 40])
        c1, c2 = torch.randn(3, 4), torch.randn(3, 4)
        on, off = torch.ones(3, dtype=torch.bool), torch.zeros(3, dtype=torch.bool)
        assert torch.equal(net(x, t, c1, drop=on), net(x, t, c2, drop=on))
        assert not torch.allclose(net(x, t, c1, drop=off), net(x, t, c2, drop=off))
        assert torch.equal(net(x, t, c1, drop=off), net(x, t, c1))


def test_control_branch_starts_at_zero():
    net = ControlUNet1D(5, 4, 3, base=16, levels=2)
    x, t, c = torch.randn(2, 24, 5), torch.tensor([3, 30]), torch.randn(2, 4)
    a = net(x, t, c, control=torch.randn(2, 24, 3))
    b = net(x, t, c, control=torch.randn(2, 24, 3))
    assert torch.equal(a, b)
    assert torch.equal(a, net(x, t, c, control=None))
    # the copy starts equal to the main encoder, and the test can fail: open the zero convs
    assert all(torch.equal(p, q) for p, q in zip(net.enc.parameters(), net.control_enc.parameters()))
    with torch.no_grad():
        for z in net.control_zero:
            z.weight.normal_(0, 0.1)
    assert not torch.allclose(net(x, t, c, control=torch.randn(2, 24, 3)), a)


def test_unet_narrower_than_its_input_learns_the_noise():
    # 48 channels through a 8-wide UNet: ε ≈ x_t at high noise must pass the skip of x_t
    d = Diffusion(50)
    net = ControlUNet1D(48, 1, None, base=8, levels=1)
    x0 = torch.zeros(64, 8, 48)
    t = torch.full((64,), 45)
    cond = torch.zeros(64, 1)
    opt = torch.optim.Adam(net.parameters(), 1e-2)
    for _ in range(60):
        loss = d.loss(net, x0, t=t, cond=cond)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.05, loss.item()


def test_schedules_and_q_sample():
    for schedule in ("cosine", "linear"):
        d = Diffusion(50, schedule)
        ac = d.alphas_cumprod
        assert ac.dtype == torch.float32 and ac.shape == (50,) and d.betas.shape == (50,)
        assert bool((ac[1:] < ac[:-1]).all()) and ac[0] > 0.99 and ac[-1] < 0.01
        assert torch.allclose(torch.cumprod(1 - d.betas.double(), 0).float(), ac, rtol=1e-4)
    d = Diffusion(50)
    x0, noise, t = torch.randn(3, 4, 2), torch.randn(3, 4, 2), torch.tensor([0, 10, 49])
    x = d.q_sample(x0, t, noise)
    a = d.alphas_cumprod[t].view(3, 1, 1)
    assert torch.allclose(x, a.sqrt() * x0 + (1 - a).sqrt() * noise)
    with pytest.raises(ValueError):
        Diffusion(50, "quadratic")


def test_loss_targets_the_noise_and_drops():
    d = Diffusion(50)
    seen = {}

    def oracle(x_t, t, drop, cond):
        seen["drop"], seen["cond"] = drop, cond
        a = d.alphas_cumprod[t][:, None]
        return (x_t - a.sqrt() * x0) / (1 - a).sqrt()  # the true noise, given x0

    x0 = torch.randn(4000, 2)
    cond = torch.randn(4000, 3)
    assert d.loss(oracle, x0, cond=cond).item() < 1e-8
    assert seen["cond"] is cond and seen["drop"].dtype == torch.bool
    assert abs(seen["drop"].float().mean().item() - 0.1) < 0.03
    d.loss(oracle, x0, drop_prob=0.0, cond=cond)
    assert not seen["drop"].any()


def _forced(model, drop_value: bool):
    return lambda x, t, drop, **kw: model(x, t, drop=torch.full_like(drop, drop_value), **kw)


def test_guidance_scales_and_determinism():
    d = Diffusion(20)
    net = GoalDenoiser(2, 2, hidden=32, layers=2)
    cond = F.one_hot(torch.tensor([0, 1, 0, 1]), 2).float()

    def sample(model, guidance, method="ddpm", seed=3, **kw):
        g = torch.Generator().manual_seed(seed)
        return d.sample(model, (4, 2), guidance=guidance, method=method, generator=g, cond=cond, **kw)

    for method in ("ddpm", "ddim"):
        assert torch.equal(sample(net, 0.0, method), sample(_forced(net, True), 1.0, method))
        assert torch.equal(sample(net, 1.0, method), sample(_forced(net, False), 1.0, method))
        assert not torch.allclose(sample(net, 0.0, method), sample(net, 1.0, method))
        assert torch.equal(sample(net, 2.5, method), sample(net, 2.5, method))
        assert not torch.allclose(sample(net, 1.0, method, seed=3), sample(net, 1.0, method, seed=4))
    # a guided ε is the batched combination of the two passes
    x, t = torch.randn(4, 2), torch.full((4,), 7)
    e_c, e_u = d.eps(_forced(net, False), x, t, 1.0, cond=cond), d.eps(_forced(net, True), x, t, 1.0, cond=cond)
    assert torch.allclose(d.eps(net, x, t, 3.0, cond=cond), e_u + 3.0 * (e_c - e_u), atol=1e-5)
    # DDIM with eta = 0 draws only x_T: it is a function of the starting noise
    g = torch.Generator().manual_seed(5)
    d.sample(net, (4, 2), method="ddim", eta=0.0, generator=g, cond=cond)
    ref = torch.Generator().manual_seed(5)
    torch.randn(4, 2, generator=ref)
    assert torch.equal(g.get_state(), ref.get_state())
    g = torch.Generator().manual_seed(5)
    d.sample(net, (4, 2), method="ddim", eta=1.0, generator=g, cond=cond)
    assert not torch.equal(g.get_state(), ref.get_state())
    assert d.ddim_timesteps(10)[0] == 19 and d.ddim_timesteps(10)[-1] == 0 and len(d.ddim_timesteps(10)) == 10
    assert d.ddim_timesteps(100) == list(range(19, -1, -1)) and d.ddim_timesteps(1) == [19]
    with pytest.raises(ValueError):
        d.sample(net, (4, 2), method="euler", cond=cond)


def _exact_eps(d: Diffusion):
    """The Bayes-optimal ε for x0 uniform on POINTS (cond one-hot: that point alone)."""
    ac = d.alphas_cumprod.double()
    pts = POINTS.double()

    def model(x_t, t, drop, cond):
        a = ac[t][:, None]
        logw = -((x_t.double()[:, None] - a.sqrt()[:, None] * pts[None]) ** 2).sum(-1) / (2 * (1 - a))
        logw = torch.where(drop[:, None], logw, logw + torch.log(cond.double() + 1e-30))
        x0 = logw.softmax(1) @ pts
        return ((x_t - a.sqrt() * x0) / (1 - a).sqrt()).float()
    return model


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
def test_sampler_with_the_exact_eps_lands_on_the_points(schedule):
    d = Diffusion(50, schedule)
    model = _exact_eps(d)
    k = torch.arange(2).repeat(64)
    cond = F.one_hot(k, 2).float()
    for method, kw in (("ddpm", {}), ("ddim", {}), ("ddim", {"eta": 1.0}), ("ddim", {"ddim_steps": 25})):
        g = torch.Generator().manual_seed(0)
        x = d.sample(model, (128, 2), method=method, generator=g, cond=cond, **kw)
        assert (x - POINTS[k]).norm(dim=1).max() < 1e-2, (method, kw)
        x = d.sample(model, (128, 2), guidance=0.0, method=method, generator=g, cond=cond, **kw)
        near = (x[:, None] - POINTS[None]).norm(dim=-1).min(1).values
        # (DDIM's last step returns E[x0 | x_t], which lies between the modes where x_t is ambiguous)
        assert (near < 0.05).float().mean() > 0.95, (method, kw)
        assert 0.2 < (x[:, 0] > 0).float().mean() < 0.8  # both modes, unconditionally
    g = torch.Generator().manual_seed(0)
    x = d.sample(model, (128, 2), method="ddim", clip=0.4, generator=g, cond=cond)
    assert x.abs().max() <= 0.4 + 1e-6


def _train(net, steps: int, batch, d: Diffusion, lr: float = 1e-2) -> None:
    """Adam with the learning rate decaying linearly to 0; ``batch()`` gives (x0, model kwargs)."""
    opt = torch.optim.Adam(net.parameters(), lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1 - i / steps)
    for _ in range(steps):
        x0, kwargs = batch()
        loss = d.loss(net, x0, **kwargs)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()


def test_goal_denoiser_learns_two_points():
    d = Diffusion(50)
    net = GoalDenoiser(2, 2, hidden=64, layers=2)

    def batch():
        k = torch.randint(0, 2, (128,))
        return POINTS[k], {"cond": F.one_hot(k, 2).float()}

    _train(net, 400, batch, d)
    k = torch.arange(2).repeat(64)
    cond = F.one_hot(k, 2).float()
    for method in ("ddpm", "ddim"):
        for guidance in (1.0, 2.0):
            g = torch.Generator().manual_seed(1)
            x = d.sample(net, (128, 2), guidance=guidance, method=method, generator=g, cond=cond)
            err = (x - POINTS[k]).norm(dim=1)
            assert err.mean() < 0.1, (method, guidance, err.mean())
            assert (err < 0.5).float().mean() > 0.95, (method, guidance)


def test_control_unet_reproduces_its_control():
    length = 12
    s = torch.linspace(0, 1, length)
    targets = torch.stack([torch.stack([torch.sin(2 * math.pi * (f * s + p)), torch.cos(math.pi * (f * s + p))], 1)
                           for f, p in ((1.0, 0.0), (0.5, 0.3), (1.5, 0.6), (0.8, 0.1))])
    d = Diffusion(50)
    net = ControlUNet1D(2, 1, 2, base=16, levels=2)

    def batch():  # the condition is constant: only the control tells which target to produce
        x0 = targets[torch.randint(0, 4, (64,))]
        return x0, {"cond": torch.zeros(64, 1), "control": x0}

    _train(net, 250, batch, d)
    k = torch.arange(4).repeat(8)
    for method, eta, bound in (("ddpm", 0.0, 0.1), ("ddim", 1.0, 0.1), ("ddim", 0.0, 0.2)):
        g = torch.Generator().manual_seed(0)
        x = d.sample(net, (32, length, 2), method=method, eta=eta, generator=g, cond=torch.zeros(32, 1),
                     control=targets[k])
        err = (x - targets[k]).norm(dim=-1).mean(1)  # mean distance per frame
        assert err.mean() < bound, (method, eta, err)
