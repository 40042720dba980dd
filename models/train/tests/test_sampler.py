import numpy as np
import pytest
import torch

from deft_train.diffusion import (
    NoiseSchedule,
    ScheduleConfig,
    clamp_torch,
    inference_stride,
    inference_timesteps,
    inpaint_torch,
    prev_timestep,
)
from deft_train.normalization import Normalizer, clamp_bounds
from deft_train.sampler import TorchDenoiser, clamp, ddim_step, ddpm_step, inpaint, sample

SCHED = NoiseSchedule()
T, C = 16, 14


def test_schedule_table():
    ac = SCHED.alphas_cumprod
    assert ac.shape == (100,) and np.all(np.diff(ac) < 0) and 0 < ac[-1] < 1e-3 and ac[0] > 0.99
    # squaredcos_cap_v2: ᾱ_t = f(t+1)/f(0), f(s) = cos²((s/N + 0.008)/1.008 · π/2), until the 0.999 cap bites
    def f(s):
        return np.cos((s / 100 + 0.008) / 1.008 * np.pi / 2) ** 2

    assert np.allclose(ac[:90], f(np.arange(1, 91)) / f(0), rtol=1e-12)
    assert np.allclose(np.cumprod(1 - SCHED.betas), ac)
    lin = NoiseSchedule(ScheduleConfig(name="linear"))
    assert np.isclose(lin.betas[0], 1e-4) and np.isclose(lin.betas[-1], 2e-2)
    card = NoiseSchedule.from_card(SCHED.to_card())
    assert np.array_equal(card.alphas_cumprod, ac) and np.allclose(card.betas, SCHED.betas)


def test_timesteps_leading():
    assert inference_timesteps(100, 25) == list(range(96, -1, -4))
    assert inference_timesteps(100, 5) == [80, 60, 40, 20, 0]
    assert inference_timesteps(100, 3) == [66, 33, 0]
    assert inference_timesteps(100, 100) == list(range(99, -1, -1))
    assert inference_timesteps(100, 1) == [0]
    assert prev_timestep(96, 100, 25) == 92 and prev_timestep(0, 100, 25) == -4
    for bad in (0, 101):
        with pytest.raises(ValueError, match="inference steps K"):
            inference_stride(100, bad)
    assert SCHED.alpha_cumprod(-4) == 1.0 and SCHED.alpha_cumprod(5) == SCHED.alphas_cumprod[5]


def test_ddpm_with_all_steps_is_ordinary_posterior(rng):
    """K = N: stride 1, and the skip-aware step must equal the textbook q(x_{t-1} | x_t, x0) with β_t."""
    x = rng.standard_normal((3, T, C)).astype(np.float32)
    x0 = rng.uniform(-1, 1, (3, T, C)).astype(np.float32)
    z = rng.standard_normal((3, T, C)).astype(np.float32)
    ac, beta = SCHED.alphas_cumprod, SCHED.betas
    for t in (99, 50, 1, 0):
        ac_prev = ac[t - 1] if t > 0 else 1.0
        mean = np.sqrt(ac_prev) * beta[t] / (1 - ac[t]) * x0 + np.sqrt(1 - beta[t]) * (1 - ac_prev) / (1 - ac[t]) * x
        var = beta[t] * (1 - ac_prev) / (1 - ac[t])
        want = mean + (np.sqrt(var) * z if t > 0 else 0)
        got = ddpm_step(x, x0, t, prev_timestep(t, 100, 100), SCHED, z)
        assert np.abs(got - want).max() < 1e-5, t


def test_ddpm_skip_step_preserves_marginal(rng):
    """x_t ~ q(x_t|x0) stepped with the true x0 to t − stride must be distributed as q(x_{t−stride}|x0).
    A step that used ᾱ[t−1] (the pre-2023 diffusers bug) would leave far too much variance."""
    m = 400_000
    x0 = np.full((m, 1, 1), 0.5, np.float32)
    for k, t in ((5, 60), (25, 48), (3, 66)):
        stride = inference_stride(100, k)
        ac_t, ac_p = SCHED.alphas_cumprod[t], SCHED.alphas_cumprod[t - stride]
        xt = (np.sqrt(ac_t) * x0 + np.sqrt(1 - ac_t) * rng.standard_normal(x0.shape)).astype(np.float32)
        xp = ddpm_step(xt, x0, t, t - stride, SCHED, rng.standard_normal(x0.shape).astype(np.float32))
        assert abs(xp.mean() - np.sqrt(ac_p) * 0.5) < 5e-3, (k, t)
        assert abs(xp.var() - (1 - ac_p)) < 5e-3, (k, t)


def test_ddim_eta0_is_deterministic_reconstruction(rng):
    x0 = rng.uniform(-1, 1, (2, T, C))
    eps = rng.standard_normal((2, T, C))
    t, tp = 60, 40
    ac = SCHED.alphas_cumprod
    xt = (np.sqrt(ac[t]) * x0 + np.sqrt(1 - ac[t]) * eps).astype(np.float32)
    got = ddim_step(xt, x0.astype(np.float32), t, tp, SCHED)
    assert np.abs(got - (np.sqrt(ac[tp]) * x0 + np.sqrt(1 - ac[tp]) * eps)).max() < 1e-5
    # last step (prev < 0) returns x0 itself
    assert np.abs(ddim_step(xt, x0.astype(np.float32), 0, -20, SCHED) - x0).max() < 1e-6
    # eta > 0 needs noise
    with pytest.raises(ValueError, match="noise is required"):
        ddim_step(xt, x0.astype(np.float32), t, tp, SCHED, eta=1.0)


def _problem(robot, rng, b=4):
    norm = Normalizer.from_robot(robot)
    xi = np.tile(robot.nominal_embodiment(), (4, 1))
    xi[1, 3] = xi[1, 10] = -1.5  # joint 4 locked at −1.5
    xi[2, [0, 7]] = [-0.5, 0.7]  # joint 1 reduced
    xi[2, 18], xi[2, 25] = 0.0, 1.0  # joint 5 velocity one-sided [0, 1]
    xi[3, 15], xi[3, 22] = -0.4, 0.2  # joint 2 velocity reduced
    xi = xi[:b]
    qs = rng.uniform(xi[:, :7], xi[:, 7:14])
    qg = rng.uniform(xi[:, :7], xi[:, 7:14])
    if b > 2:  # one-sided joint 5 of sample 2 may only move up
        qg[2, 4] = max(qg[2, 4], qs[2, 4])
    return norm, norm.pos(qs), norm.pos(qg), norm.embodiment(xi)


class Recorder:
    """A deliberately bad denoiser (wild outputs) that records what the sampler feeds it."""

    def __init__(self, rng):
        self.rng, self.inputs, self.timesteps = rng, [], []

    def __call__(self, x, t, xi, task):
        self.inputs.append(x.copy())
        self.timesteps.append(t.copy())
        return (3.0 * self.rng.standard_normal(x.shape)).astype(np.float32)


@pytest.mark.parametrize("scheduler,k", [("ddpm", 5), ("ddim", 5), ("ddpm", 25)])
def test_clamp_and_inpaint_invariants_every_step(robot, rng, scheduler, k):
    norm, s, g, xi = _problem(robot, rng)
    b = len(s)
    rec = Recorder(np.random.default_rng(1))
    init = rng.standard_normal((b, T, C)).astype(np.float32) * 3
    noise = rng.standard_normal((k, b, T, C)).astype(np.float32)
    out, hist = sample(rec, s, g, xi, [0, 1, 0, 1], init, SCHED, steps=k, scheduler=scheduler, step_noise=noise,
                       trace=True)
    lo, hi = clamp_bounds(xi, T)
    assert [int(t[0]) for t in rec.timesteps] == inference_timesteps(100, k)
    for arr in rec.inputs + hist:  # the model's input and every x0_hat
        assert np.all(arr >= lo) and np.all(arr <= hi)
        assert np.array_equal(arr[:, 0, :7], s) and np.array_equal(arr[:, -1, :7], g)
        assert np.all(arr[:, [0, -1], 7:] == 0)
    assert np.array_equal(out, hist[-1])
    # locked joint: every waypoint at the lock; one-sided velocity: never negative
    q, qd = norm.traj_inv(out)
    assert np.allclose(q[1, :, 3], -1.5, atol=1e-5)
    assert np.all(qd[2, :, 4] >= 0)
    assert np.all(q >= robot.q_lo - 1e-5) and np.all(q <= robot.q_hi + 1e-5)


def test_sampler_determinism_and_noise_dependence(robot, rng, small_model):
    _, s, g, xi = _problem(robot, rng, b=3)
    den = TorchDenoiser(small_model)
    init = rng.standard_normal((3, T, C)).astype(np.float32)
    noise = rng.standard_normal((5, 3, T, C)).astype(np.float32)
    kw = dict(steps=5, scheduler="ddpm", step_noise=noise)
    a = sample(den, s, g, xi, [0, 1, 1], init, SCHED, **kw)
    b = sample(den, s, g, xi, [0, 1, 1], init.copy(), SCHED, **kw)
    assert np.array_equal(a, b)
    c = sample(den, s, g, xi, [0, 1, 1], init, SCHED, steps=5, scheduler="ddpm", step_noise=noise * 1.01)
    assert np.abs(a - c).max() > 1e-4
    # the noise of the last step (t = 0) is never used
    noise2 = noise.copy()
    noise2[-1] = 99.0
    again = sample(den, s, g, xi, [0, 1, 1], init, SCHED, steps=5, scheduler="ddpm", step_noise=noise2)
    assert np.array_equal(a, again)


def test_sampler_input_errors(robot, rng):
    _, s, g, xi = _problem(robot, rng, b=2)
    init = np.zeros((2, T, C), np.float32)
    def den(x, t, e, k):
        return x

    with pytest.raises(ValueError, match="step_noise"):
        sample(den, s, g, xi, [0, 1], init, SCHED, steps=5, scheduler="ddpm")
    with pytest.raises(ValueError, match=r"step_noise has shape \(4, 2, 16, 14\)"):
        sample(den, s, g, xi, [0, 1], init, SCHED, steps=5, step_noise=np.zeros((4, 2, T, C)))
    with pytest.raises(ValueError, match=r"embodiment has shape \(2, 27\)"):
        sample(den, s, g, xi[:, :27], [0, 1], init, SCHED, steps=5, scheduler="ddim")
    with pytest.raises(ValueError, match="task index"):
        sample(den, s, g, xi, [0, 2], init, SCHED, steps=5, scheduler="ddim")
    with pytest.raises(ValueError, match="scheduler"):
        sample(den, s, g, xi, [0, 1], init, SCHED, steps=5, scheduler="euler")


def test_numpy_and_torch_inpaint_clamp_agree(robot, rng):
    _, s, g, xi = _problem(robot, rng)
    x = (3 * rng.standard_normal((4, T, C))).astype(np.float32)
    a = clamp(inpaint(x, s, g), xi)
    b = clamp_torch(inpaint_torch(torch.from_numpy(x), torch.from_numpy(s), torch.from_numpy(g)),
                    torch.from_numpy(xi)).numpy()
    assert np.array_equal(a, b)


def test_sample_raw_denormalizes(robot, rng):
    from deft_train.sampler import sample_raw

    norm, s, g, xi = _problem(robot, rng, b=3)
    xi_raw = norm.embodiment_inv(xi)
    def den(x, t, e, k):  # predicts the mid-range, zero velocity
        return np.zeros_like(x)

    q, qd, x0 = sample_raw(den, norm, norm.pos_inv(s), norm.pos_inv(g), xi_raw, [0, 1, 0],
                           np.zeros((3, T, C), np.float32), SCHED, steps=5, scheduler="ddim")
    assert q.shape == (3, T, 7) and qd.shape == (3, T, 7)
    assert np.abs(q[:, 0] - norm.pos_inv(s)).max() < 1e-5
    mid = np.clip((robot.q_lo + robot.q_hi) / 2, xi_raw[:, None, :7], xi_raw[:, None, 7:14])
    assert np.abs(q[:, 1:-1] - mid).max() < 1e-4
    assert np.allclose(qd[:, 1:-1], np.clip(0.0, xi_raw[:, None, 14:21], xi_raw[:, None, 21:]))
