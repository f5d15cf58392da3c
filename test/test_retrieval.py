"""Retrieval for the retrieval-augmented G (t2a_model.retrieval) on fixture clips with known captions:
a training sentence never retrieves a clip of a caption group it describes, a new sentence retrieves the
clips of the captions like it, and a sentence's samples start from distinct exemplars."""

import numpy as np
import pytest

from t2a_model.data import Clip
from t2a_model.retrieval import ExemplarBank

VERBS = ["waves", "drinks", "dances", "claps", "jumps"]


def _clips():
    """Two caption groups per verb (3 clips each); one caption shared by the two 'waves' groups."""
    rng = np.random.default_rng(0)
    clips, g = [], 0
    for v in VERBS:
        for variant in ("a man", "a woman"):
            caps = [f"{variant} {v} happily", f"{variant} {v} slowly"]
            if v == "waves":
                caps.append("someone waves")
            for _ in range(3):
                clips.append(Clip(clip_id=f"{len(clips) + 1:04d}", action=rng.normal(size=(32, 24)).astype(np.float32),
                                  captions=tuple(caps), group=g))
            g += 1
    return clips


def test_training_sentences_never_retrieve_their_own_caption_groups():
    clips = _clips()
    bank = ExemplarBank(clips, candidates=4)
    sentences = sorted({s for c in clips for s in c.captions})
    cands = bank.training_candidates(sentences)
    assert cands.shape == (len(sentences), 4)
    for s, row in zip(sentences, cands):
        own = {c.group for c in clips if s in c.captions}
        assert own and not own & set(bank.groups[row].tolist()), (s, own, bank.groups[row])
    # the other gender's group of the same verb is the nearest thing left
    row = cands[sentences.index("a man dances happily")]
    assert {clips[i].captions[0] for i in row[:3]} == {"a woman dances happily"}
    # a caption of two groups excludes both: what is left is another verb
    row = cands[sentences.index("someone waves")]
    assert not {"waves" in clips[i].captions[0] for i in row} - {False}


def test_a_new_sentence_retrieves_the_captions_like_it_and_samples_differ():
    clips = _clips()
    bank = ExemplarBank(clips, candidates=6)
    assert bank.groups_described("a girl drinks a coffee") == set()
    cand = bank.candidates("a girl drinks a coffee")
    assert {clips[i].captions[0].split()[2] for i in cand} == {"drinks"}
    ex = bank.exemplars("a girl drinks a coffee", 6, 3, np.random.default_rng(5))
    assert ex.shape == (6, 3, 32, 24) and ex.dtype == np.float32
    idx = bank.draw(cand, 6, 3, np.random.default_rng(5))
    assert len(set(idx[:, 0].tolist())) == 6, "the samples' first exemplars repeat while candidates are left"
    assert all(len(set(r.tolist())) == 3 for r in idx), "one sample's exemplars repeat"
    assert set(idx.ravel().tolist()) <= set(cand.tolist())
    np.testing.assert_array_equal(idx, bank.draw(cand, 6, 3, np.random.default_rng(5)))  # seeded
    np.testing.assert_array_equal(ex, bank.actions[idx])
    with pytest.raises(ValueError, match="no clip left"):
        bank.candidates("a man waves", exclude_groups=set(range(len(VERBS) * 2)))
    with pytest.raises(ValueError, match="candidates must be"):
        ExemplarBank(clips, candidates=0)


def test_sentence_states_retrieve_like_motions_where_the_words_differ_and_keep_the_exclusion():
    """With E's states in the similarity (state_weight), a sentence whose words are in no caption still
    retrieves the captions whose states are like its own; training sentences still never retrieve their
    own caption groups; weight 0 gives the lookup's similarity back."""
    clips = _clips()
    bank = ExemplarBank(clips, candidates=6)
    lookup_only = bank.candidates("a person sips tea")
    # a stand-in for E's mean states: one direction per verb, and "sips" on the "dances" direction (which
    # the words' own similarity would not give: without states the lookup finds the "drinks" captions)
    axis = {v: i for i, v in enumerate(VERBS)} | {"sips": VERBS.index("dances")}

    def encode(sentences):
        out = np.full((len(sentences), 8), 0.01)
        for r, s in enumerate(sentences):
            for w in s.split():
                if w in axis:
                    out[r, axis[w]] += 1.0
        return out

    bank.use_states(encode, 2.0)
    cand = bank.candidates("a person sips tea")
    assert {clips[i].captions[0].split()[2] for i in lookup_only} == {"drinks"}
    assert {clips[i].captions[0].split()[2] for i in cand} == {"dances"}
    sentences = sorted({s for c in clips for s in c.captions})
    for s, row in zip(sentences, bank.training_candidates(sentences)):
        own = {c.group for c in clips if s in c.captions}
        assert not own & set(bank.groups[row].tolist()), (s, own)
    bank.use_states(encode, 0.0)
    np.testing.assert_array_equal(bank.candidates("a person sips tea"), lookup_only)
    with pytest.raises(ValueError, match="state weight"):
        bank.use_states(encode, -1.0)
