"""A NumPy twin of :class:`t2a_model.model.Generator` for fast CPU sampling.

The same function as ``Generator.forward`` (Eqs. 8-17), rearranged so that each frame
costs one matrix product with the cell's state instead of four:

* c_t = sum_i alpha_ti h_i (Eq. 10) enters the cell only through linear maps (U_x' in
  Eq. 11, U_g in Eq. 16), so those maps are applied to the few text states h_i once per
  sentence, and each frame only mixes the results with alpha_t (T_i <= 40 values per
  sample, against n = 256 for c_t itself);
* Eq. 17 feeds Eq. 11 linearly (x_{t-1} = W_x g_{t-1} + b_x), and g_t (Eq. 16) is linear
  in o'_t * C'_t, c_t and z_t; so all that the next frame needs from g_t -- the attention
  query W_a g_t + b_a (Eq. 8), the gates' input (W_gx W_xx W_x + W_gg) g_t + W_gx H_x' z_{t+1}
  + const (Eqs. 11-15) -- and the output x_t = W_x g_t + b_x are one product of
  [o'_t * C'_t, z_t, z_{t+1}, 1] with a folded matrix, plus alpha_t times per-sentence terms;
* sigmoid(a) = (1 + tanh(a / 2)) / 2, with the halving of a (and the outer one) folded into
  the matrices: exact, as scaling by 1/2 is; so one tanh covers all four gates;
* the first frame uses the given x_0 with g_0 = 0.

A retrieval-augmented G (``cfg.k_exemplars > 0``) adds, per sample and frame, the exemplars' terms
to the gates (their poses enter x'_t linearly: through U_x' as x_{t-1}'s exemplar part, and through
W_r), all computed before the loop in one product, and its exemplar pose to x_t.

Samples of one sentence share its text states, so the encoder runs once per sentence and
the decoder takes ``reps`` samples of each (keys U_a h_i and the per-sentence terms are
computed once). The state is kept as (features, samples) columns, the faster layout for
OpenBLAS's products with few samples. The folded matrices are computed in float64 once, then
kept in float32; ``test/test_model.py`` checks the result against the PyTorch module.
"""

from __future__ import annotations

import numpy as np

from .model import Generator


class FastGenerator:
    """G (Eqs. 8-17) for ``reps`` samples of each of S sentences; see the module's docstring."""

    def __init__(self, G: Generator):
        cfg = G.cfg
        self.cfg = cfg
        n, nx, nxp, nz = cfg.n, cfg.n_x, cfg.n_x_proj, cfg.n_z
        sd = {k: v.detach().cpu().double().numpy() for k, v in G.state_dict().items()}
        Wa, ba = sd["attention.W_a.weight"], sd["attention.W_a.bias"]
        X, bX = sd["cell.x_proj.weight"], sd["cell.x_proj.bias"]
        Xx, Xc, Xz = X[:, :nx], X[:, nx:nx + n], X[:, nx + n:]
        Gw, bG = sd["cell.gates.weight"], sd["cell.gates.bias"]
        Gx, Gg = Gw[:, :nxp], Gw[:, nxp:]
        O, bO = sd["cell.out.weight"], sd["cell.out.bias"]
        Og, Oc, Oz = O[:, :n], O[:, n:2 * n], O[:, 2 * n:]  # W_g, U_g, H_s (Eq. 16)
        Wx, bx, x0 = sd["W_x.weight"], sd["W_x.bias"], sd["x0"]
        half = np.ones(4 * n)
        half[:3 * n] = 0.5  # o', f', i' enter tanh halved
        # rows of y: [query (n), gates (4n), x (n_x)]; from g: Y g
        Y = np.concatenate([Wa, half[:, None] * (Gx @ Xx @ Wx + Gg), Wx], axis=0)
        m = Gx @ (Xx @ bx + bX) + bG  # the gates' constant for t >= 2
        self.W = np.concatenate([  # [o' * C' (as 2 o' * C'), z_t, z_{t+1}, 1] -> y
            0.5 * Y @ Og, Y @ Oz,
            np.concatenate([np.zeros((n, nz)), half[:, None] * (Gx @ Xz), np.zeros((nx, nz))]),
            (Y @ bO + np.concatenate([ba, half * m, bx]))[:, None]], axis=1).astype(np.float32)
        self.R_T = np.concatenate([half[:, None] * (Gx @ Xc), Y @ Oc]).T.astype(np.float32)  # c -> [gates, y]
        self.Ua_T = sd["attention.U_a.weight"].T.astype(np.float32)
        self.va = sd["attention.v_a.weight"][0].astype(np.float32)
        self.y_init = np.concatenate([ba, half * (Gx @ (Xx @ x0 + bX) + bG)]).astype(np.float32)  # g_0 = 0
        self.Zg0 = (half[:, None] * (Gx @ Xz)).astype(np.float32)  # H_x' z_1 for the first frame
        self.k = cfg.k_exemplars
        if self.k:  # [r^1_{t-1}, r^1_t, mean_j r^j_t] -> the gates (x_{t-1}'s exemplar part, then W_r)
            Wr = sd["W_r.weight"]
            self.Ex_T = (half[:, None] * (Gx @ np.concatenate([Xx, Wr], axis=1))).T.astype(np.float32)
        self.plan = None
        if cfg.compose:  # ExemplarPlan's MLP, transposed for row-vector products
            self.plan = tuple(sd[f"plan.{a}.{b}"].T.astype(np.float32) if b == "weight" else sd[f"plan.{a}.{b}"]
                              .astype(np.float32) for a in ("hidden", "out") for b in ("weight", "bias"))

    def base(self, h: np.ndarray, mask: np.ndarray, z: np.ndarray | None, reps: int,
             exemplars: np.ndarray) -> np.ndarray:
        """The clip G edits (B, T_o, n_x): :meth:`t2a_model.model.Generator.base` in NumPy."""
        if self.plan is None:
            return exemplars[:, 0].astype(np.float32)
        Wh, bh, Wo, bo = self.plan
        B, k, T, nx = exemplars.shape
        m = mask.astype(np.float32)[..., None]
        s = np.repeat((h * m).sum(1) / np.maximum(m.sum(1), 1), reps, axis=0)  # (B, n)
        z1 = np.zeros((B, self.cfg.n_z), np.float32) if z is None else z[:, 0]
        u = np.tanh(np.concatenate([s, z1, exemplars.mean(2, dtype=np.float32).reshape(B, k * nx)], 1) @ Wh + bh) @ Wo + bo
        w = np.exp(u[:, :k] - u[:, :k].max(1, keepdims=True))
        w /= w.sum(1, keepdims=True)
        speed = np.exp(np.float32(np.log(self.cfg.warp_speed)) * np.tanh(u[:, k]))
        offset = np.float32(self.cfg.warp_offset) * np.tanh(u[:, k + 1])
        mid = np.float32((T - 1) / 2)
        tau = np.clip(mid + offset[:, None] + (np.arange(T, dtype=np.float32) - mid) * speed[:, None], 0, T - 1)
        i0 = np.clip(np.floor(tau), 0, T - 2).astype(np.int64)
        f = (tau - i0)[:, None, :, None]
        rows = np.arange(B)[:, None, None]
        ex = exemplars.astype(np.float32, copy=False)
        r = ex[rows, np.arange(k)[None, :, None], i0[:, None, :]] * (1 - f) + ex[rows, np.arange(k)[None, :, None], i0[:, None, :] + 1] * f
        out = (w[:, :, None, None] * r).sum(1, dtype=np.float32)
        if self.cfg.blend_gain:  # compose_exemplars' energy-keeping gain
            mean = out.mean(1, keepdims=True)
            out = mean + (out - mean) * ((w * w).sum(1) ** np.float32(-self.cfg.blend_gain))[:, None, None]
        return out.astype(np.float32)

    def __call__(self, h: np.ndarray, mask: np.ndarray, z: np.ndarray | None, reps: int = 1,
                 exemplars: np.ndarray | None = None) -> np.ndarray:
        """h (S, T_i, n) float32, mask (S, T_i) bool, z (S * reps, T_o, n_z) or None, ``reps``
        samples per sentence (sample k of sentence s is row s * reps + k, as repeat_interleave
        orders them), ``exemplars`` (S * reps, k, T_o, n_x) for a retrieval-augmented G
        -> x (S * reps, T_o, n_x)."""
        if (exemplars is not None) != bool(self.k):
            raise ValueError(f"this G takes {self.k or 'no'} exemplars per sample")
        if z is None and reps > 1 and exemplars is None:  # z = 0: the samples of a sentence are all the same
            return np.repeat(self(h, mask, None), reps, axis=0)
        cfg, n, nz = self.cfg, self.cfg.n, self.cfg.n_z
        S, Ti, T = h.shape[0], h.shape[1], cfg.T_o
        B, ng, ny = S * reps, 4 * n, self.W.shape[0]
        f32 = np.float32
        # per sentence: keys U_a h_i, one copy per sample (S, T_i, n, reps), and c-terms h_i -> [gates, y]
        h2 = h.reshape(S * Ti, n)
        Uh = np.repeat((h2 @ self.Ua_T).reshape(S, Ti, n, 1), reps, axis=3)
        Rh = np.ascontiguousarray((h2 @ self.R_T).reshape(S, Ti, ng + ny).transpose(0, 2, 1))  # (S, 4n + ny, T_i)
        neg = np.where(mask, f32(0), f32(-np.inf))[:, :, None]  # (S, T_i, 1)
        # the product's right side per frame: [2 o' * C', z_t, z_{t+1}, 1] (n + 2 n_z + 1, B)
        A = np.empty((T, n + 2 * nz + 1, B), f32)
        A[:, n:] = 0
        A[:, -1] = 1
        y = np.empty((ny, B), f32)  # [query, gates less the c-part, x]: y_{t-1} at the start of frame t
        y[:n + ng] = self.y_init[:, None]
        if z is not None:
            zt = z.transpose(1, 2, 0)  # (T, n_z, B)
            A[:, n:n + nz] = zt
            A[:-1, n + nz:n + 2 * nz] = zt[1:]
            y[n:n + ng] += self.Zg0 @ zt[0]
        xs = np.empty((T, ny - n - ng, B), f32)
        extra = base = None
        if exemplars is not None:
            r1 = self.base(h, mask, z, reps, exemplars)  # (B, T, n_x): the clip G edits
            phi = np.concatenate([np.concatenate([r1[:, :1], r1[:, :-1]], axis=1), r1,
                                  exemplars.mean(1, dtype=f32)], axis=-1)  # (B, T, 3 n_x)
            extra = np.ascontiguousarray((phi @ self.Ex_T).transpose(1, 2, 0))  # (T, 4n, B)
            base = r1.transpose(1, 2, 0)  # (T, n_x, B)
        C = np.zeros((n, B), f32)
        act = np.empty((S, Ti, n, reps), f32)
        ar = np.empty((S, ng + ny, reps), f32)
        y3 = y.reshape(ny, S, reps)
        query = y3[:n].transpose(1, 0, 2)[:, None]  # (S, 1, n, reps)
        gates, gates3 = y[n:n + ng], y3[n:n + ng].transpose(1, 0, 2)
        yy3 = y3.transpose(1, 0, 2)
        o, f, i, cand = gates[:n], gates[n:2 * n], gates[2 * n:3 * n], gates[3 * n:]
        one, half = f32(1.0), f32(0.5)
        for t in range(T):
            np.add(Uh, query, out=act)
            np.tanh(act, out=act)
            beta = self.va @ act  # (S, T_i, reps), Eq. 8
            beta += neg
            beta -= beta.max(axis=1, keepdims=True)
            alpha = np.exp(beta, out=beta)
            alpha /= alpha.sum(axis=1, keepdims=True)  # Eq. 9
            np.matmul(Rh, alpha, out=ar)  # Eq. 10, through U_x' and U_g
            gates3 += ar[:, :ng]  # Eqs. 11-14, halved for o', f', i'
            if extra is not None:
                gates += extra[t]
            np.tanh(gates, out=gates)
            gates[:3 * n] += one  # 2 o', 2 f', 2 i'
            cand *= i
            C *= f
            C += cand
            C *= half  # Eq. 15
            At = A[t]
            np.multiply(o, C, out=At[:n])
            np.matmul(self.W, At, out=y)  # Eq. 16, then from g_t: query, gates, x_t
            yy3 += ar[:, ng:]
            xs[t] = y[n + ng:]  # Eq. 17
            if base is not None:
                xs[t] += base[t]
        return np.ascontiguousarray(xs.transpose(2, 0, 1))


class FastEncoder:
    """A NumPy twin of :class:`t2a_model.model.TextEncoder` (Eqs. 2-7): a sentence is a handful
    of LSTM steps, run once per sentence however many samples are drawn, and keeping the whole
    sampling path in NumPy avoids handing the two cores back and forth between PyTorch's and
    NumPy's thread pools."""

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
