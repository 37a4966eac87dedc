# Dev script (needs numpy + torch; not used by CI): offline check of arm model variants on one run
# folder. usage: DROPALL=1 python tools/efficiency_model_prototype.py RUN_DIR K none,accel,accel2,accel2-lin
"""Prototype: does a history input make the arm model predict where controllers end?
Train on the first K real episodes of a run, predict the descriptors of the later controllers
closed loop on the model with the env's termination rules on predicted angles."""
import sys, numpy as np, torch
torch.set_num_threads(1)
N = 20; L = 1.0 / N; DT = 0.01; LIM = np.pi - np.pi / 6
WALLS = [[0.49, 0.0, 0.02, 0.2], [0.49, 0.8, 0.02, 0.2], [0.0, 0.49, 0.2, 0.02], [0.8, 0.49, 0.2, 0.02]]

def fk(theta):  # (B, n) -> (B, n+1, 2)
    phi = np.pi / 2 + np.cumsum(theta, axis=1)
    p = np.zeros(theta.shape[:1] + (N + 1, 2)); p[:, 0] = 0.5
    p[:, 1:, 0] = 0.5 + np.cumsum(L * np.cos(phi), axis=1)
    p[:, 1:, 1] = 0.5 + np.cumsum(L * np.sin(phi), axis=1)
    return p

def illegal(theta_cur, ee_cur, nxt, omega_last, walls=True):
    p = fk(nxt)
    ee = p[:, -1]
    bad = np.linalg.norm(ee - ee_cur, axis=1) / 2 + omega_last > 1.0
    bad |= (p < 0).any(axis=(1, 2)) | (p >= 1).any(axis=(1, 2))
    if walls:
        for x, y, w, h in WALLS:
            bad |= ((p[..., 0] > x) & (p[..., 0] < x + w) & (p[..., 1] > y) & (p[..., 1] < y + h)).any(axis=1)
    d = np.abs(p[:, :, None, :] - p[:, None, :, :]).sum(-1)
    iu = np.triu_indices(N + 1, 1)
    bad |= (d[:, iu[0], iu[1]] < 0.95 * L).any(axis=1)
    return bad

def ctrl(params, obs):  # params (B, 560), obs (B, 22)
    o, a, h = obs.shape[1], N, 10
    i = 0
    W0 = params[:, i:i + o * h].reshape(-1, o, h); i += o * h
    W1 = params[:, i:i + h * h].reshape(-1, h, h); i += h * h
    W2 = params[:, i:i + h * a].reshape(-1, h, a); i += h * a
    b0 = params[:, i:i + h]; i += h
    b1 = params[:, i:i + h]; i += h
    b2 = params[:, i:i + a]
    sig = lambda x: 1 / (1 + np.exp(-x))
    x = sig(np.einsum('bi,bij->bj', obs, W0) + b0)
    x = sig(np.einsum('bi,bij->bj', x, W1) + b1)
    return np.clip(np.tanh(np.einsum('bi,bij->bj', x, W2) + b2), -1, 1)

def obs_of(theta):
    return np.concatenate([theta / np.pi, fk(theta)[:, -1]], axis=1)

def real_rollout(params, H=250):
    B = len(params)
    theta = np.tile(np.linspace(4 * np.pi / N, np.pi / N, N), (B, 1)); omega = np.zeros((B, N))
    done = np.zeros(B, bool); length = np.full(B, H)
    for t in range(H):
        a = ctrl(params, obs_of(theta))
        for s in range(2):
            nxt = np.clip(theta + omega * DT + a / 2 * DT ** 2, -LIM, LIM)
            bad = illegal(theta, fk(theta)[:, -1], nxt, omega[:, -1]) & ~done
            ok = ~bad & ~done
            omega[ok] = (nxt[ok] - theta[ok]) / DT; theta[ok] = nxt[ok]
            newly = bad
            length[newly] = t + 1; done |= newly
        if done.all(): break
    return obs_of(theta)[:, -2:], length


class Ens(torch.nn.Module):
    def __init__(self, i, o, M=4, H=128):
        super().__init__()
        self.w = torch.nn.ParameterList(); self.b = torch.nn.ParameterList()
        dims = [i, H, H, o]
        for a, b in zip(dims[:-1], dims[1:]):
            self.w.append(torch.nn.Parameter(torch.randn(M, a, b) / (2 * a ** .5)))
            self.b.append(torch.nn.Parameter(torch.zeros(M, 1, b)))
    def forward(self, x):  # (M, B, i)
        for k, (w, b) in enumerate(zip(self.w, self.b)):
            x = torch.bmm(x, w) + b
            if k < len(self.w) - 1: x = x * torch.sigmoid(x)
        return x

def features(obs, prev, act, hist, pact=None):
    if hist == 'none': return np.concatenate([obs, act], 1)
    if hist.split('-')[0].endswith('2'): return np.concatenate([obs, obs - prev, pact, act], 1)
    return np.concatenate([obs, obs - prev, act], 1)

def target(obs, prev, nxt, hist):
    if hist.startswith('accel'): return (nxt - obs) - (obs - prev)
    return nxt - obs

def fit(X, Y, M=4, epochs=60, seed=0):
    torch.manual_seed(seed)
    mx, sx = X.mean(0), X.std(0) + 1e-8; my, sy = Y.mean(0), Y.std(0) + 1e-8
    Xn = torch.tensor((X - mx) / sx, dtype=torch.float32); Yn = torch.tensor((Y - my) / sy, dtype=torch.float32)
    net = Ens(X.shape[1], Y.shape[1], M)
    opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=5e-5)
    n = len(X); bs = 256
    for ep in range(epochs):
        perm = torch.stack([torch.randperm(n) for _ in range(M)])
        for s in range(0, n, bs):
            idx = perm[:, s:s + bs]
            out = net(Xn[idx])
            loss = ((out - Yn[idx]) ** 2).mean()
            opt.zero_grad(); loss.backward(); opt.step()
    def pred(x):
        with torch.no_grad():
            xn = torch.tensor((x - mx) / sx, dtype=torch.float32)
            out = net(xn[None].expand(M, -1, -1)).mean(0).numpy()
        return out * sy + my
    return pred

def fit_lin(X, Y, lam=1e-6):
    mx, sx = X.mean(0), X.std(0) + 1e-12
    Xn = np.c_[(X - mx) / sx, np.ones(len(X))]
    W = np.linalg.solve(Xn.T @ Xn + lam * len(X) * np.eye(Xn.shape[1]), Xn.T @ Y)
    return lambda x: np.c_[(x - mx) / sx, np.ones(len(x))] @ W

def fit_mix(X, Y):
    lin = fit_lin(X, Y)
    nn = fit(X, Y - lin(X))
    return lambda x: lin(x) + nn(x)

def model_rollout(pred, params, hist, H=250):
    B = len(params)
    theta0 = np.tile(np.linspace(4 * np.pi / N, np.pi / N, N), (B, 1))
    s = obs_of(theta0); prev = s.copy()
    done = np.zeros(B, bool); length = np.full(B, H)
    for t in range(H):
        a = ctrl(params, s)
        if t == 0: pa = np.zeros_like(a)
        if hist == 'oracle':
            y = np.zeros_like(s); y[:, :N] = (0.5 * pa + 1.5 * a) * DT**2 / np.pi
        else:
            y = pred(features(s, prev, a, hist, pa))
        nx = s + y + ((s - prev) if hist.startswith('accel') or hist == 'oracle' else 0)
        nx[:, :N] = np.clip(nx[:, :N], -LIM/np.pi, LIM/np.pi)
        pa = np.where(done[:, None], pa, a)
        # project EE onto angles
        nx[:, -2:] = fk(nx[:, :N] * np.pi)[:, -1]
        om = (nx[:, N - 1] - s[:, N - 1]) * np.pi / (2 * DT)
        bad = illegal(s[:, :N] * np.pi, s[:, -2:], nx[:, :N] * np.pi, om) & ~done
        nx[bad] = s[bad]; nx[done] = s[done]
        length[bad] = t + 1; done |= bad
        prev, s = np.where(done[:, None], prev, s), nx
        if done.all(): break
    return s[:, -2:], length

import os
DROPALL = os.environ.get('DROPALL') == '1'
def main():
    run = sys.argv[1]; K = int(sys.argv[2]); hists = sys.argv[3].split(',')
    z = np.load(run + '/data.npz'); e = np.load(run + '/evaluated.npz')
    ep = z['episode']; obs, act, nxt = z['obs'], z['act'], z['next_obs']
    prev = obs.copy()
    same = np.r_[False, ep[1:] == ep[:-1]]
    prev[same] = obs[np.where(same)[0] - 1]
    pact = np.zeros_like(act); pact[same] = act[np.where(same)[0] - 1]
    last = np.r_[ep[1:] != ep[:-1], True]
    tr = (ep < K) & ~(last & (z['lengths'][ep] < 250) if DROPALL else False)
    test = np.arange(K, len(e['bd']))
    P = e['params'][test]; bd = e['bd'][test]
    rb, rl = real_rollout(P)
    print('real env check: max bd diff', np.abs(rb - bd).max(), 'len mean', rl.mean())
    for hist in hists:
        if hist == 'oracle': pred = None
        else:
            X = features(obs[tr], prev[tr], act[tr], hist, pact[tr]); Y = target(obs[tr], prev[tr], nxt[tr], hist)
            base = hist.split('-')[0]
            pred = fit_lin(X, Y) if hist.endswith('-lin') else fit_mix(X, Y) if hist.endswith('-mix') else fit(X, Y)
        pb, pl = model_rollout(pred, P, hist)
        err = np.linalg.norm(pb - bd, axis=1)
        cell = lambda b: np.clip(np.floor(b * 10), 0, 9).astype(int)
        hit = (cell(pb) == cell(bd)).all(1).mean()
        # dynamics only: error at the real end time
        print(f'{hist:6s} K={K} n={len(test)} bd err median {np.median(err):.3f} hit {hit:.2f} '
              f'len |err| median {np.median(np.abs(pl - rl)):.1f} corr {np.corrcoef(pl, rl)[0, 1]:.2f}', flush=True)

main()
