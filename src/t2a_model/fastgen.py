"""A NumPy twin of :class:`t2a_model.model.Generator` for fast CPU sampling.

The same function as ``Generator.forward`` (Eqs. 8-17), rearranged for a batch of a few
sentences, where the eager-PyTorch loop is bound by per-operator overhead:

* the noise terms of Eqs. 11 and 16 (H_x' z_t and H_s z_t) are computed for all frames
  at once before the loop;
* Eq. 17 feeds Eq. 11 linearly (x_{t-1} = W_x g_{t-1} + b_x), so for t >= 2 the gates of
  Eqs. 12-15 are folded into one product with [g_{t-1}, c_t]:
  gates = (W_gx W_xx W_x + W_gg) g_{t-1} + (W_gx U_x') c_t + (W_gx H_x') z_t + const;
  the first frame uses the given x_0 with g_0 = 0;
* the outputs x_t = W_x g_t + b_x are one product after the loop.

The folded matrices are computed in float64 once, then kept in float32.
``test/test_model.py`` checks it against the PyTorch module.
"""

from __future__ import annotations

import numpy as np

from .model import Generator


class FastGenerator:
    def __init__(self, G: Generator):
        cfg = G.cfg
        self.cfg = cfg
        n, nx, nxp = cfg.n, cfg.n_x, cfg.n_x_proj
        sd = {k: v.detach().cpu().double().numpy() for k, v in G.state_dict().items()}
        Wa, ba = sd["attention.W_a.weight"], sd["attention.W_a.bias"]
        X, bX = sd["cell.x_proj.weight"], sd["cell.x_proj.bias"]
        Xx, Xc, Xz = X[:, :nx], X[:, nx:nx + n], X[:, nx + n:]
        Gw, bG = sd["cell.gates.weight"], sd["cell.gates.bias"]
        Gx, Gg = Gw[:, :nxp], Gw[:, nxp:]
        O, bO = sd["cell.out.weight"], sd["cell.out.bias"]
        Wx, bx, x0 = sd["W_x.weight"], sd["W_x.bias"], sd["x0"]
        f32 = np.float32
        self.Ua_T = sd["attention.U_a.weight"].T.astype(f32)
        self.va = sd["attention.v_a.weight"][0].astype(f32)
        self.Wa_T, self.ba = Wa.T.astype(f32), ba.astype(f32)
        Mg, Mc, Mz = Gx @ Xx @ Wx + Gg, Gx @ Xc, Gx @ Xz
        self.W_gc = np.concatenate([Mg, Mc], axis=1).T.astype(f32)  # (2n, 4n)
        self.Mc_T = Mc.T.astype(f32)
        self.Mz_T = Mz.T.astype(f32)
        self.m = (Gx @ (Xx @ bx + bX) + bG).astype(f32)  # t >= 2
        self.m1 = (Gx @ (Xx @ x0 + bX) + bG).astype(f32)  # t = 1: x_0 given, g_0 = 0
        self.O_T = O[:, :2 * n].T.astype(f32)  # [W_g U_g] for [o' * C', c]
        self.Oz_T = O[:, 2 * n:].T.astype(f32)  # H_s
        self.bO = bO.astype(f32)
        self.Wx_T, self.bx = Wx.T.astype(f32), bx.astype(f32)

    def __call__(self, h: np.ndarray, mask: np.ndarray, z: np.ndarray | None) -> np.ndarray:
        """h (B, T_i, n) float32, mask (B, T_i) bool, z (B, T_o, n_z) or None -> x (B, T_o, n_x)."""
        cfg, n = self.cfg, self.cfg.n
        B, T = h.shape[0], cfg.T_o
        Uh = h @ self.Ua_T
        neg = np.where(mask, np.float32(0), np.float32(-np.inf))
        if z is None:
            ZG = np.broadcast_to(self.m, (B, T, 4 * n)).copy()
            ZO = np.broadcast_to(self.bO, (B, T, n))
        else:
            ZG = z @ self.Mz_T + self.m
            ZO = z @ self.Oz_T + self.bO
        ZG[:, 0] += self.m1 - self.m
        g = np.zeros((B, n), np.float32)
        C = np.zeros((B, n), np.float32)
        gc = np.empty((B, 2 * n), np.float32)
        oc_c = np.empty((B, 2 * n), np.float32)
        gs = np.empty((B, T, n), np.float32)
        Ti = h.shape[1]
        act = np.empty_like(Uh)
        for t in range(T):
            np.add(Uh, (g @ self.Wa_T + self.ba)[:, None, :], out=act)
            np.tanh(act, out=act)
            beta = (act.reshape(B * Ti, n) @ self.va).reshape(B, Ti) + neg  # Eq. 8
            beta -= beta.max(axis=1, keepdims=True)
            alpha = np.exp(beta)
            alpha /= alpha.sum(axis=1, keepdims=True)  # Eq. 9
            c = np.einsum("bi,bin->bn", alpha, h)  # Eq. 10
            if t == 0:
                gates = c @ self.Mc_T + ZG[:, 0]
            else:
                gc[:, :n], gc[:, n:] = g, c
                gates = gc @ self.W_gc + ZG[:, t]
            s = np.tanh(gates[:, :3 * n] * np.float32(0.5))  # sigmoid(x) = (1 + tanh(x / 2)) / 2:
            s += np.float32(1.0)  # one fast ufunc instead of exp and a division
            s *= np.float32(0.5)  # o', f', i'
            C = s[:, n:2 * n] * C + s[:, 2 * n:] * np.tanh(gates[:, 3 * n:])  # Eq. 15
            oc_c[:, :n], oc_c[:, n:] = s[:, :n] * C, c
            g = oc_c @ self.O_T + ZO[:, t]  # Eq. 16
            gs[:, t] = g
        return gs @ self.Wx_T + self.bx  # Eq. 17


class FastEncoder:
    """A NumPy twin of :class:`t2a_model.model.TextEncoder` (Eqs. 2-7), for the same reason:
    a sentence is a handful of LSTM steps, and keeping the whole sampling path in NumPy
    avoids handing the two cores back and forth between PyTorch's and NumPy's thread pools."""

    def __init__(self, E):
        sd = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in E.state_dict().items()}
        self.We_T, self.be = sd["W_e.weight"].T, sd["W_e.bias"]
        self.Wih_T, self.Whh_T = sd["lstm.weight_ih_l0"].T, sd["lstm.weight_hh_l0"].T
        self.b = sd["lstm.bias_ih_l0"] + sd["lstm.bias_hh_l0"]
        self.n = self.Whh_T.shape[0]

    def __call__(self, e: np.ndarray) -> np.ndarray:
        """e (B, T_i, n_e) float32 -> h (B, T_i, n), PyTorch's LSTM gate order (i, f, g, o)."""
        B, T, n = e.shape[0], e.shape[1], self.n
        xg = (e @ self.We_T + self.be) @ self.Wih_T + self.b  # input part of all gates, all words
        h = np.zeros((B, n), np.float32)
        c = np.zeros((B, n), np.float32)
        out = np.empty((B, T, n), np.float32)
        half = np.float32(0.5)
        for t in range(T):
            gates = xg[:, t] + h @ self.Whh_T
            s = np.tanh(gates * half) * half + half  # sigmoid, for i, f and o alike
            g = np.tanh(gates[:, 2 * n:3 * n])
            c = s[:, n:2 * n] * c + s[:, :n] * g
            h = s[:, 3 * n:] * np.tanh(c)
            out[:, t] = h
        return out
