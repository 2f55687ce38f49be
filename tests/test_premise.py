import torch

from anfis_torch.premise import AdamPremise, JangStep


def _matlab_stepsize(errors, ss0=0.01, dec=0.9, inc=1.1):
    """A line-by-line port of the rule in MATLAB's stepsize.c for one system:
    returns the step size used in each epoch."""
    ss, last_dec, last_inc, used = ss0, 0, 0, []
    for i in range(len(errors)):
        used.append(ss)
        e = errors
        if i >= 4:
            if i - last_dec >= 4 and e[i] < e[i - 1] > e[i - 2] < e[i - 3] > e[i - 4]:
                ss *= dec
                last_dec = i
                continue
            if i - last_inc >= 4 and e[i] < e[i - 1] < e[i - 2] < e[i - 3] < e[i - 4]:
                ss *= inc
                last_inc = i
    return used


def test_step_size_rule_matches_matlab_per_system():
    g = torch.Generator().manual_seed(3)
    S, E = 6, 60
    # system 0 falls steadily (MATLAB log: 0.011 after epoch 5, 0.0121 after 9, ...)
    errs = torch.rand(S, E, generator=g, dtype=torch.float64)
    errs[0] = torch.linspace(1.0, 0.1, E, dtype=torch.float64)
    errs[1] = torch.tensor([1.0, 0.5] * (E // 2), dtype=torch.float64)  # oscillates
    p = torch.zeros(S, 1, 1, dtype=torch.float64, requires_grad=True)
    opt = JangStep([p], initial_step=0.01)
    used = []
    for i in range(E):
        p.grad = torch.ones_like(p)
        used.append(opt.step_size.clone())
        opt.step(errs[:, i])
    used = torch.stack(used, 1)  # (S, E)
    for s in range(S):
        torch.testing.assert_close(used[s], torch.tensor(_matlab_stepsize(errs[s].tolist()),
                                                         dtype=torch.float64))
    assert abs(used[0, 5].item() - 0.011) < 1e-15 and abs(used[0, 9].item() - 0.0121) < 1e-15
    assert used[1, -1] < 0.01


def test_jang_step_has_length_k_per_system():
    a = torch.zeros(3, 2, 2, dtype=torch.float64, requires_grad=True)
    b = torch.zeros(3, 2, 2, dtype=torch.float64, requires_grad=True)
    opt = JangStep([a, b], initial_step=0.05)
    a.grad = torch.randn(3, 2, 2, dtype=torch.float64)
    b.grad = torch.randn(3, 2, 2, dtype=torch.float64)
    b.grad[2] = 0.0
    a.grad[2] = 0.0  # zero gradient: no step (MATLAB skips ||g|| = 0)
    ga, gb = a.grad.clone(), b.grad.clone()
    opt.step(torch.ones(3, dtype=torch.float64))
    moved = torch.cat([a.detach().flatten(1), b.detach().flatten(1)], 1)
    length = moved.norm(dim=1)
    torch.testing.assert_close(length[:2], torch.full((2,), 0.05, dtype=torch.float64))
    assert length[2] == 0
    # direction: against the gradient
    g = torch.cat([ga.flatten(1), gb.flatten(1)], 1)
    cos = (moved[:2] * -g[:2]).sum(1) / (length[:2] * g[:2].norm(dim=1))
    torch.testing.assert_close(cos, torch.ones(2, dtype=torch.float64))


def test_adam_matches_torch_adam_in_raw_units():
    p1 = torch.randn(2, 3, 2, dtype=torch.float64, requires_grad=True)
    p2 = p1.detach().clone().requires_grad_(True)
    ours = AdamPremise([p1], lr=0.05)
    ref = torch.optim.Adam([p2], lr=0.05, eps=1e-8)
    for _ in range(5):
        g = torch.randn(2, 3, 2, dtype=torch.float64)
        p1.grad, p2.grad = g.clone(), g.clone()
        ours.step(torch.ones(2))
        ref.step()
    torch.testing.assert_close(p1, p2)


def test_adam_scaled_step_is_fraction_of_range():
    p = torch.zeros(1, 1, 1, dtype=torch.float64, requires_grad=True)
    span = torch.full((1, 1, 1), 20.0, dtype=torch.float64)
    opt = AdamPremise([p], [span], lr=0.01)
    p.grad = torch.full_like(p, 3.0)
    opt.step(torch.ones(1))
    assert abs(p.item() + 0.2) < 1e-6  # first Adam step = lr * span
