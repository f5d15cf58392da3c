"""The named loss terms of stage 2 (Algorithm 1) beyond Eq. 1, each a scalar tensor.

Eq. 1's own terms are :func:`t2a_model.model.discriminator_loss` (D's real/fake loss) and
:func:`t2a_model.model.generator_loss` (G's non-saturating loss). Here, what the ``cpu`` and
``retrieval`` schedules add (models/MODEL_CARD.md):

* :func:`d_matching` / :func:`g_matching`: D's contrastive matching head (:meth:`Discriminator.match`)
  learns which sentence of the batch each real action belongs to; G gets the same loss on its samples.
* :func:`best_of_k`: of G's K samples of a pair, the one closest to the real action is pulled to it.
* :func:`edit_band`: the size of a sample's edit of a clip held in [minimum, maximum]: the novelty band
  (the edit of the first exemplar) and the cap on the free edit on top of the composed exemplars
  (:func:`composed_edit_cap`) of the retrieval-augmented G.

``amp`` is the training's precision context (:mod:`t2a_model.precision`); the losses are taken in float32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .model import matching_loss


def d_matching(D, x, h, mask, groups, amp) -> torch.Tensor:
    """D's matching loss on the real pairs: InfoNCE of each real action x (B, T, 24) against the batch's
    sentences (E's states h, ``mask``); other captions of the action's caption group (``groups`` (B,))
    are not counted as negatives."""
    with amp():
        xv, tv = D.match(x, h, mask)
    own = torch.arange(len(x), device=x.device)
    return matching_loss(xv.float(), tv.float(), own, groups, groups)


def g_matching(D, fake, h, mask, groups, amp) -> torch.Tensor:
    """G's matching loss: the same InfoNCE on its K samples (B K, T, 24) of each of the B sentences (the
    sentences' vectors held fixed), so every sample of a sentence must be told apart from the batch's
    other sentences' actions."""
    K = len(fake) // len(h)
    with amp():
        fv, tv = D.match(fake, h, mask)
    own = torch.arange(len(h), device=fake.device)
    return matching_loss(fv.float(), tv.float().detach(), own.repeat_interleave(K), groups.repeat_interleave(K), groups)


def best_of_k(fake_k: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Best-of-K reconstruction (Bhattacharyya et al. 2018): for K samples (B, K, T, 24) under different z
    of each pair, the squared error per frame of the one closest to the real action x (B, T, 24), mean over
    the batch. It fits the data without making G ignore z."""
    err = ((fake_k - x[:, None]) ** 2).sum(-1).mean(-1)  # (B, K)
    return err.min(1).values.mean()


def edit_band(fake: torch.Tensor, base: torch.Tensor, minimum: float, maximum: float = float("inf")) -> torch.Tensor:
    """How far each sample's edit of the clip ``base`` (RMS per pose value) falls outside [minimum, maximum]:
    mean of relu(minimum - rms) + relu(rms - maximum).

    As the novelty band (``base`` the first exemplar): a retrieval-augmented G must not return its exemplar
    unchanged (the lookup's novelty is 0; real held-out clips are 0.16 from their nearest training clip), and
    an edit past ``maximum`` leaves the real motion it starts from (a first run without it drifted to larger
    edits and lost realism: models/MODEL_CARD.md)."""
    rms = ((fake - base) ** 2).mean((1, 2)).clamp_min(1e-12).sqrt()
    return (F.relu(minimum - rms) + F.relu(rms - maximum)).mean()


def composed_edit_cap(G, fake, h, mask, z, exemplars, maximum: float, amp) -> torch.Tensor:
    """The cap on G's free per-frame edit: :func:`edit_band` (0, ``maximum``) of the samples against the clip
    that G composes from the same exemplars and z before editing it (:meth:`Generator.base`)."""
    with amp():
        base = G.base(h, mask, z, exemplars)
    return edit_band(fake.float(), base.float(), 0.0, maximum)
