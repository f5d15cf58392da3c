"""The Text2Action networks (Ahn et al., ICRA 2018, Sec. III), one module per concept.

Shapes: B batch, T_i words, T_o = 32 frames, n = 256 hidden units, n_e word-embedding
size, n_x = 24 pose values, n_z = 16 noise values.

Where the paper writes a sum of several matrix products plus a bias
(e.g. Eq. 11, x'_t = W_x' x_{t-1} + U_x' c_t + H_x' z_t + b_x'), the code uses one
``nn.Linear`` over the concatenated inputs: the same function with the matrices stacked
side by side, and one kernel call instead of three.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

from .pose import NUM_FRAMES, POSE_DIM


@dataclass
class T2AConfig:
    n_e: int = 50  #: word-embedding size (GloVe 6B 50-d; the paper does not state its word2vec size)
    n_e_proj: int = 128  #: size of e'_t = W_e' e_t + b_e' (Eq. 2)
    n: int = 256  #: LSTM hidden size of E, G and D
    n_x: int = POSE_DIM  #: pose vector size
    n_x_proj: int = 256  #: size of x'_t (Eq. 11)
    n_z: int = 16  #: noise per frame
    T_o: int = NUM_FRAMES  #: output frames (3.2 s at 10 fps)
    max_words: int = 40  #: longest accepted sentence, in tokens
    z_rho: float = 0.0  #: frame-to-frame correlation of z_t (0: the paper's i.i.d. draw; see sample_z)
    #: retrieved exemplar clips per sample (0: the paper's G; see :class:`Generator` and t2a_model.retrieval)
    k_exemplars: int = 0
    #: compose the edited clip from all k exemplars (blend weights and a time warp, :class:`ExemplarPlan`)
    #: instead of editing the first one alone
    compose: bool = False
    #: a composing G's re-timing range: fastest speed (1/warp_speed the slowest) and largest shift, frames
    warp_speed: float = 1.25
    warp_offset: float = 3.0
    #: energy-keeping blend: the composed clip's motion about its mean posture is scaled by (sum_j w_j^2)^-p
    #: (0: a plain blend; 0.5: the variance of k uncorrelated motions kept; see :func:`compose_exemplars`)
    blend_gain: float = 0.0
    #: retrieval similarity: weight of the cosine of E's mean sentence states beside the lookup's
    #: (t2a_model.retrieval.ExemplarBank.use_states; 0: the lookup's similarity alone)
    state_weight: float = 0.0
    #: retrieval: the clips of the most similar captions that a sample's exemplars are drawn from
    #: (t2a_model.retrieval.ExemplarBank; a model saved without the field was trained with 10)
    candidates: int = 10

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "T2AConfig":
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


#: the settings of a retrieval-augmented G that a training schedule sets (t2a_model.train.SCHEDULES)
RETRIEVAL_FIELDS = ("k_exemplars", "compose", "warp_speed", "warp_offset", "blend_gain", "state_weight", "candidates")


def retrieval_config(cfg: T2AConfig, sched: dict) -> T2AConfig:
    """``cfg`` with the retrieval-augmented G's settings of a schedule (or a run's info) that it sets."""
    import dataclasses

    return dataclasses.replace(cfg, **{f: type(getattr(cfg, f))(sched[f]) for f in RETRIEVAL_FIELDS
                                       if sched.get(f) is not None})


def sample_z(batch: int, cfg: T2AConfig, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """z_1..z_To, each z_t ~ N(0, I) with n_z values (Eq. 11), shape (batch, T_o, n_z).

    With ``cfg.z_rho = 0`` the frames are drawn independently, as in the paper. With
    0 < rho < 1 they form a stationary AR(1) process, z_t = rho z_{t-1} + sqrt(1 - rho^2) e_t:
    every z_t is still exactly N(0, I), but consecutive frames are correlated, so noise
    moves the pose smoothly instead of making it jitter.
    """
    eps = torch.randn(batch, cfg.T_o, cfg.n_z, generator=generator)
    rho = float(cfg.z_rho)
    if rho:  # the recursion in float32, as torch computes rho * z + k * eps, in NumPy for speed
        e = eps.numpy()
        z = np.empty_like(e)
        z[:, 0] = e[:, 0]
        r, k = np.float32(rho), np.float32((1.0 - rho * rho) ** 0.5)
        for t in range(1, cfg.T_o):
            np.multiply(z[:, t - 1], r, out=z[:, t])
            z[:, t] += k * e[:, t]
        eps = torch.from_numpy(z)
    return eps if device is None else eps.to(device)


class TextEncoder(nn.Module):
    """E: an LSTM over e'_t = W_e' e_t + b_e' (Eqs. 2-7); returns its states h_1..h_Ti."""

    def __init__(self, cfg: T2AConfig):
        super().__init__()
        self.W_e = nn.Linear(cfg.n_e, cfg.n_e_proj)  # Eq. 2
        self.lstm = nn.LSTM(cfg.n_e_proj, cfg.n, batch_first=True)  # Eqs. 3-7

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        """e: (B, T_i, n_e) -> h: (B, T_i, n). Padding follows the words, so it cannot
        change the states of real words; the attention masks it out."""
        h, _ = self.lstm(self.W_e(e))
        return h


class Attention(nn.Module):
    """Eqs. 8-10: beta_ti = v_a^T tanh(W_a g_{t-1} + U_a h_i + b_a), alpha = softmax(beta),
    c_t = sum_i alpha_ti h_i; padded positions get alpha = 0."""

    def __init__(self, n_query: int, n_key: int, n_att: int):
        super().__init__()
        self.W_a = nn.Linear(n_query, n_att)  # W_a and b_a
        self.U_a = nn.Linear(n_key, n_att, bias=False)
        self.v_a = nn.Linear(n_att, 1, bias=False)

    def keys(self, h: torch.Tensor) -> torch.Tensor:
        """U_a h_i, computed once per sequence: (B, T_i, n_att)."""
        return self.U_a(h)

    def forward(self, g_prev, h, Uh, mask):
        """g_prev (B, n_query), h (B, T_i, n_key), Uh (B, T_i, n_att), mask (B, T_i) bool."""
        beta = self.v_a(torch.tanh(Uh + self.W_a(g_prev).unsqueeze(1))).squeeze(-1)  # Eq. 8
        beta = beta.masked_fill(~mask, float("-inf"))
        alpha = torch.softmax(beta, dim=-1)  # Eq. 9
        c = torch.bmm(alpha.unsqueeze(1), h).squeeze(1)  # Eq. 10
        return c, alpha


class GeneratorCell(nn.Module):
    """The paper's modified LSTM cell (Eqs. 11-16).

    x'_t = W_x' x_{t-1} + U_x' c_t + H_x' z_t + b_x'                     (Eq. 11)
    o'_t, f'_t, i'_t = sigma(W x'_t + U g_{t-1} + b)                      (Eqs. 12-14)
    C'_t = f'_t * C'_{t-1} + i'_t * tanh(W_C x'_t + U_C g_{t-1} + b_C)    (Eq. 15)
    g_t = W_g (o'_t * C'_t) + U_g c_t + H_s z_t + b_g                     (Eq. 16)

    With ``n_z = 0`` this is the discriminator's cell (w_t = 0 in place of z).
    """

    def __init__(self, n_x: int, n_c: int, n_z: int, n_x_proj: int, n: int):
        super().__init__()
        self.n, self.n_z = n, n_z
        self.x_proj = nn.Linear(n_x + n_c + n_z, n_x_proj)  # [W_x' U_x' H_x'], b_x' (Eq. 11)
        self.gates = nn.Linear(n_x_proj + n, 4 * n)  # o', f', i', C~ (Eqs. 12-15)
        self.out = nn.Linear(n + n_c + n_z, n)  # [W_g U_g H_s], b_g (Eq. 16)

    def forward(self, x_prev, c, z, g_prev, C_prev, extra=None):
        """``extra`` (B, n_x_proj), if given, is added to x'_t (the exemplar term of the retrieval-augmented G)."""
        xz = (x_prev, c) if z is None else (x_prev, c, z)
        x_p = self.x_proj(torch.cat(xz, dim=-1))
        if extra is not None:
            x_p = x_p + extra
        o, f, i, cand = self.gates(torch.cat((x_p, g_prev), dim=-1)).chunk(4, dim=-1)
        C = torch.sigmoid(f) * C_prev + torch.sigmoid(i) * torch.tanh(cand)
        oc = torch.sigmoid(o) * C
        g = self.out(torch.cat((oc, c) if z is None else (oc, c, z), dim=-1))
        return g, C


class ExemplarPlan(nn.Module):
    """How a composing G builds the clip it edits from its k exemplars (our addition, models/MODEL_CARD.md).

    From the sentence (the mean of E's states over its words), the sample's first noise frame z_1 and the
    exemplars' mean poses, a small MLP gives blend weights w (softmax over the k clips) and a time warp
    (a speed within [1/warp_speed, warp_speed] and an offset within +-warp_offset frames, about the clip's
    middle; :class:`T2AConfig`). The
    composed clip is sum_j w_j r^j(tau_t), each exemplar read at the warped time tau_t by linear
    interpolation (held at its ends): blends and re-timings of real motions stay close to real motions
    (measured in the model card), which a free per-frame edit does not. Its last layer starts at zero, so
    training starts from weights softmax(FIRST_LOGIT, 0, ...) and no warp.
    """

    HIDDEN = 64
    FIRST_LOGIT = 2.0  #: the first exemplar's starting blend logit (the others 0)

    def __init__(self, cfg: T2AConfig):
        super().__init__()
        k = cfg.k_exemplars
        self.k, self.T = k, cfg.T_o
        self.speed, self.offset = float(cfg.warp_speed), float(cfg.warp_offset)
        self.hidden = nn.Linear(cfg.n + cfg.n_z + k * cfg.n_x, self.HIDDEN)
        self.out = nn.Linear(self.HIDDEN, k + 2)
        nn.init.zeros_(self.out.weight)
        with torch.no_grad():
            self.out.bias.zero_()
            self.out.bias[0] = self.FIRST_LOGIT

    def forward(self, h, mask, z1, exemplars):
        """h (B, T_i, n), mask (B, T_i), z1 (B, n_z), exemplars (B, k, T, n_x) -> w (B, k), tau (B, T)."""
        m = mask.to(h.dtype)[..., None]
        s = (h * m).sum(1) / m.sum(1).clamp_min(1)
        u = self.out(torch.tanh(self.hidden(torch.cat((s, z1, exemplars.mean(2).flatten(1)), dim=-1))))
        w = torch.softmax(u[:, :self.k], dim=-1)
        speed = torch.exp(np.log(self.speed) * torch.tanh(u[:, self.k]))
        offset = self.offset * torch.tanh(u[:, self.k + 1])
        mid = (self.T - 1) / 2
        t = torch.arange(self.T, dtype=h.dtype, device=h.device)
        tau = (mid + offset[:, None] + (t - mid) * speed[:, None]).clamp(0, self.T - 1)
        return w, tau


def compose_exemplars(exemplars: torch.Tensor, w: torch.Tensor, tau: torch.Tensor, gain: float = 0.0) -> torch.Tensor:
    """sum_j w_j r^j(tau_t): exemplars (B, k, T, n_x), w (B, k), tau (B, T) in [0, T - 1] -> (B, T, n_x).

    A blend of motions that do not move together moves less than each of them: the variance of its
    deviation from its mean posture is about sum_j w_j^2 of theirs. ``gain`` p > 0 scales that deviation
    by (sum_j w_j^2)^-p (p = 0.5 keeps the variance; the mean posture over the clip stays the blend's)."""
    T = exemplars.shape[2]
    i0 = tau.detach().floor().clamp(0, T - 2).long()  # (B, T)
    f = (tau - i0.to(tau.dtype))[:, None, :, None]  # (B, 1, T, 1); the gradient reaches tau through f
    idx = i0[:, None, :, None].expand(-1, exemplars.shape[1], -1, exemplars.shape[3])
    r = exemplars.gather(2, idx) * (1 - f) + exemplars.gather(2, idx + 1) * f
    out = (w[:, :, None, None] * r).sum(1)
    if gain:
        mean = out.mean(1, keepdim=True)
        out = mean + (out - mean) * (w * w).sum(1).pow(-gain)[:, None, None]
    return out


class Generator(nn.Module):
    """G: attention decoder producing x_1..x_To from x_0, the text states and z (Eqs. 8-17).

    In stage 1 the same module is the autoencoder's text-to-action decoder, fed z = 0.

    Retrieval-augmented (``cfg.k_exemplars = k > 0``; our addition, see models/MODEL_CARD.md): each
    sample also gets k real training clips of similar sentences (``exemplars`` (B, k, T_o, n_x), from
    :mod:`t2a_model.retrieval`), and G edits the first of them instead of drawing a motion from nothing:

    x'_t gains R [r^1_t ; mean_j r^j_t] (R: ``W_r``, zero at the start), the exemplars' poses at frame t;
    x_t = r^1_t + W_x g_t + b_x (Eq. 17 as a residual on the exemplar), with x_0 = r^1_1, the exemplar's
    first pose. With W_x and W_r zero, G returns its exemplar unchanged: training starts from the lookup's
    realism and learns how to vary it for the sentence and z.

    A composing G (``cfg.compose``) puts in place of r^1 the clip its :class:`ExemplarPlan` builds from all
    k exemplars (a blend of them, re-timed), from the sentence, z_1 and the exemplars (:meth:`base`).

    Sampling on a CPU does not run this module: :class:`t2a_model.sample.Text2Action` runs its NumPy
    twin, :class:`t2a_model.fastgen.FastGenerator` (and :class:`~t2a_model.fastgen.FastEncoder` for E),
    which reads these weights. A change to :class:`Attention`, :class:`GeneratorCell`, this forward pass
    or :class:`TextEncoder` must be made there too; ``test/test_model.py`` checks the twins against
    these modules.
    """

    def __init__(self, cfg: T2AConfig):
        super().__init__()
        self.cfg = cfg
        self.attention = Attention(cfg.n, cfg.n, cfg.n)
        self.cell = GeneratorCell(cfg.n_x, cfg.n, cfg.n_z, cfg.n_x_proj, cfg.n)
        self.W_x = nn.Linear(cfg.n, cfg.n_x)  # Eq. 17: x_t = W_x g_t + b_x
        self.register_buffer("x0", torch.zeros(cfg.n_x))  # the paper's x_0: mean first pose
        if cfg.k_exemplars:
            self.W_r = nn.Linear(2 * cfg.n_x, cfg.n_x_proj, bias=False)  # exemplar poses -> x'_t
            nn.init.zeros_(self.W_r.weight)
            if cfg.compose:
                self.plan = ExemplarPlan(cfg)
        elif cfg.compose:
            raise ValueError("compose needs exemplars (k_exemplars > 0)")

    def base(self, h, mask, z, exemplars) -> torch.Tensor:
        """The clip G edits (B, T_o, n_x): the first exemplar, or for a composing G the plan's blend."""
        if not self.cfg.compose:
            return exemplars[:, 0]
        w, tau = self.plan(h, mask, z[:, 0], exemplars)
        return compose_exemplars(exemplars, w, tau, self.cfg.blend_gain)

    def make_residual(self) -> None:
        """Turn a decoder's output layer into the exemplar edit: W_x, b_x and x_0 zero (G then returns
        its exemplar unchanged); used when a retrieval-augmented G starts from stage 1's decoder."""
        if not self.cfg.k_exemplars:
            raise ValueError("only a retrieval-augmented G (k_exemplars > 0) edits exemplars")
        with torch.no_grad():
            self.W_x.weight.zero_()
            self.W_x.bias.zero_()
            self.x0.zero_()

    def forward(self, h: torch.Tensor, mask: torch.Tensor, z: torch.Tensor | None = None,
                exemplars: torch.Tensor | None = None) -> torch.Tensor:
        """h (B, T_i, n), mask (B, T_i), z (B, T_o, n_z) or None for zeros, exemplars (B, k, T_o, n_x) for a
        retrieval-augmented G (else None) -> x (B, T_o, n_x)."""
        B, n, T = h.shape[0], self.cfg.n, self.cfg.T_o
        if z is None:
            z = h.new_zeros(B, T, self.cfg.n_z)
        if (exemplars is not None) != bool(self.cfg.k_exemplars):
            raise ValueError(f"this G takes {self.cfg.k_exemplars or 'no'} exemplars per sample, got "
                             f"{'none' if exemplars is None else tuple(exemplars.shape)}")
        Uh = self.attention.keys(h)
        g = h.new_zeros(B, n)
        C = h.new_zeros(B, n)
        if exemplars is None:
            base, extra = None, None
            x = self.x0.expand(B, -1)
        else:
            base = self.base(h, mask, z, exemplars)  # (B, T, n_x): the clip G edits
            extra = self.W_r(torch.cat((base, exemplars.mean(1)), dim=-1))  # (B, T, n_x_proj)
            x = base[:, 0] + self.x0
        out = []
        for t in range(T):
            c, _ = self.attention(g, h, Uh, mask)
            g, C = self.cell(x, c, z[:, t], g, C, None if extra is None else extra[:, t])
            x = self.W_x(g) if base is None else base[:, t] + self.W_x(g)
            out.append(x)
        return torch.stack(out, dim=1)


class Discriminator(nn.Module):
    """D: the same attention decoder run over a real or generated action, w_t = 0 in place
    of z; D = sigma(W_d d_To + b_d). Returns the logit (apply sigmoid for D).

    Beside the paper's real/fake output, :meth:`match` scores how well actions fit sentences
    in contrastive form (our addition, see models/MODEL_CARD.md): an LSTM over the action (its
    own, so that the real/fake cell is not taken over by the matching task) gives an action
    vector, the mean of E's states a sentence vector, and their cosine is the score, so one
    batch scores every action against every sentence.
    """

    def __init__(self, cfg: T2AConfig, n_match: int = 128):
        super().__init__()
        self.cfg = cfg
        self.attention = Attention(cfg.n, cfg.n, cfg.n)
        self.cell = GeneratorCell(cfg.n_x, cfg.n, 0, cfg.n_x_proj, cfg.n)
        self.W_d = nn.Linear(cfg.n, 1)
        self.match_lstm = nn.LSTM(cfg.n_x, cfg.n, batch_first=True)
        self.match_x = nn.Linear(cfg.n, n_match, bias=False)
        self.match_t = nn.Sequential(nn.Linear(cfg.n, cfg.n), nn.Tanh(), nn.Linear(cfg.n, n_match, bias=False))

    def match(self, x: torch.Tensor, h: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Unit action vectors (B_x, n_match) of x (B_x, T_o, n_x) and sentence vectors (B_h, n_match)."""
        _, (d, _) = self.match_lstm(x)
        m = mask.to(h.dtype)[..., None]
        t_vec = self.match_t((h * m).sum(1) / m.sum(1).clamp_min(1))
        return F.normalize(self.match_x(d[-1]), dim=-1), F.normalize(t_vec, dim=-1)

    def forward(self, x: torch.Tensor, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x (B, T_o, n_x), h (B, T_i, n), mask (B, T_i) -> logits (B,)."""
        B, n = x.shape[0], self.cfg.n
        Uh = self.attention.keys(h)
        d = h.new_zeros(B, n)
        C = h.new_zeros(B, n)
        for t in range(x.shape[1]):
            c, _ = self.attention(d, h, Uh, mask)
            d, C = self.cell(x[:, t], c, None, d, C)
        return self.W_d(d).squeeze(-1)


class ActionToText(nn.Module):
    """Stage 1's action-to-text decoder (Fig. 8): an LSTM encodes the action, an attention
    decoder reconstructs the word embeddings e'_1..e'_Ti (teacher-forced on e_{t-1})."""

    def __init__(self, cfg: T2AConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = nn.LSTM(cfg.n_x, cfg.n, batch_first=True)
        self.attention = Attention(cfg.n, cfg.n, cfg.n)
        self.cell = nn.LSTMCell(cfg.n_e + cfg.n, cfg.n)
        self.W_o = nn.Linear(cfg.n, cfg.n_e)

    def forward(self, x: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        """x (B, T_o, n_x), e (B, T_i, n_e) -> e_hat (B, T_i, n_e)."""
        a, _ = self.encoder(x)
        Ua = self.attention.keys(a)
        amask = torch.ones(a.shape[:2], dtype=torch.bool, device=a.device)
        B, n = x.shape[0], self.cfg.n
        s = x.new_zeros(B, n)
        m = x.new_zeros(B, n)
        prev = x.new_zeros(B, self.cfg.n_e)
        out = []
        for t in range(e.shape[1]):
            c, _ = self.attention(s, a, Ua, amask)
            s, m = self.cell(torch.cat((prev, c), dim=-1), (s, m))
            out.append(self.W_o(s))
            prev = e[:, t]
        return torch.stack(out, dim=1)


class Autoencoder(nn.Module):
    """Stage 1 (Fig. 8): text -> action (E, then G fed z = 0) -> text."""

    def __init__(self, cfg: T2AConfig):
        super().__init__()
        self.cfg = cfg
        self.E = TextEncoder(cfg)
        self.G = Generator(cfg)
        self.A2T = ActionToText(cfg)

    def forward(self, e, mask):
        h = self.E(e)
        x_hat = self.G(h, mask)
        e_hat = self.A2T(x_hat, e)
        return x_hat, e_hat


def autoencoder_loss(x, x_hat, e, e_hat, mask, a1: float = 1.0, a2: float = 5.0):
    """L_a = a1/T_o sum_t ||x_t - x^_t||^2 + a2/T_i sum_t ||e_t - e'_t||^2, batch mean.

    Returns (L_a, action term, text term); padded words do not count.
    """
    l_x = ((x - x_hat) ** 2).sum(-1).mean(-1)  # (B,)
    m = mask.float()
    l_e = (((e - e_hat) ** 2).sum(-1) * m).sum(-1) / m.sum(-1).clamp_min(1)
    l_x, l_e = l_x.mean(), l_e.mean()
    return a1 * l_x + a2 * l_e, l_x, l_e


def matching_loss(x_vec, t_vec, owner, x_groups, t_groups, tau: float = 0.1):
    """InfoNCE of actions against sentences: x_vec (N, d) are actions, t_vec (S, d) sentences,
    ``owner`` (N,) the index of each action's own sentence; other sentences of the action's
    caption group (``x_groups`` (N,), ``t_groups`` (S,)) are not counted as negatives."""
    logits = x_vec @ t_vec.T / tau  # (N, S)
    same = (x_groups[:, None] == t_groups[None, :])
    same[torch.arange(len(owner), device=owner.device), owner] = False
    return F.cross_entropy(logits.masked_fill(same, float("-inf")), owner)


def discriminator_loss(real_logit, fake_logit):
    """-V(D, G) of Eq. 1: -[log D(x, c) + log(1 - D(G(z, c), c))]."""
    return (F.binary_cross_entropy_with_logits(real_logit, torch.ones_like(real_logit))
            + F.binary_cross_entropy_with_logits(fake_logit, torch.zeros_like(fake_logit)))


def generator_loss(fake_logit):
    """The non-saturating generator loss: maximise log D(G(z, c), c)."""
    return F.binary_cross_entropy_with_logits(fake_logit, torch.ones_like(fake_logit))
