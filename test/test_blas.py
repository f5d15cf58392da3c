"""Generation and the retrieval's sentence states run with one BLAS thread (t2a_model.blas), and the
caller's BLAS threads are given back afterwards: after a call, after an error, and when the limit is
held by nested or concurrent callers. Checked with threadpoolctl's report inside the real encoder and
generator calls of the default model (wrapped to look, not replaced)."""

import threading

import pytest
import scipy.linalg  # noqa: F401  (SciPy's own OpenBLAS is loaded: the limit must cover it too)
from threadpoolctl import threadpool_info, threadpool_limits

from t2a_model.blas import one_blas_thread
from t2a_model.sample import models_dir

pytestmark = pytest.mark.skipif(not (models_dir() / "t2a_gan" / "model.safetensors").is_file(),
                                reason=f"no shipped model in {models_dir()}")


def blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


class Looking:
    """Calls the real twin (encoder or generator) and records the BLAS threads in force during each call."""

    def __init__(self, part):
        self.part, self.seen = part, []

    def __call__(self, *a, **kw):
        self.seen.append(blas_threads())
        return self.part(*a, **kw)


@pytest.fixture(scope="module")
def model():
    """The default model (the retrieval-augmented GAN with the dataset, else the paper's GAN): both sample
    through the NumPy twins."""
    from t2a_model import Text2Action

    return Text2Action.load()


@pytest.fixture
def looking(model):
    real = model._fast
    enc, gen = Looking(real[0]), Looking(real[1])
    model._fast = (enc, gen)
    yield enc, gen
    model._fast = real


@pytest.fixture
def caller_two_threads():
    """The caller runs with 2 BLAS threads (OpenBLAS's default on 2 cores), so that 1 inside is the limit's."""
    with threadpool_limits(limits=2, user_api="blas"):
        if set(blas_threads()) != {2}:
            pytest.skip(f"cannot give NumPy's and SciPy's BLAS 2 threads here: {threadpool_info()}")
        yield


def test_generation_and_sentence_states_run_with_one_blas_thread_and_restore_the_callers(model, looking,
                                                                                        caller_two_threads):
    enc, gen = looking
    model.generate("a woman drinks a coffee", 16, seed=0)
    model.generate(["a man walks", "a person plays the violin"], 3, seed=1)
    assert set(blas_threads()) == {2}  # the caller's setting is back
    model.sentence_states(["a man walks", "a girl is dancing"])  # Text2Action.load's states of the captions
    assert set(blas_threads()) == {2}
    assert len(enc.seen) == 3 and len(gen.seen) == 2  # the twins did run, and were seen
    assert all(set(s) == {1} for s in enc.seen + gen.seen), (enc.seen, gen.seen)


def test_the_callers_blas_threads_come_back_after_an_error(model, looking, caller_two_threads):
    enc, _ = looking
    with pytest.raises(ValueError):
        model.generate("a man walks", 0)
    with pytest.raises(ValueError):
        model.generate("", 1)
    assert set(blas_threads()) == {2}
    model.generate("a man walks", 1, seed=0)
    assert [set(s) for s in enc.seen] == [{1}]


def test_nested_uses_keep_the_limit_until_the_outermost_leaves(model, looking, caller_two_threads):
    enc, _ = looking
    with one_blas_thread():
        assert set(blas_threads()) == {1}
        model.generate("a woman drinks a coffee", 1, seed=0)
        assert set(blas_threads()) == {1}  # the inner end did not give the caller's 2 back
    assert set(blas_threads()) == {2}
    assert [set(s) for s in enc.seen] == [{1}]


#: a node's process: the caller's 2 BLAS threads set in the main thread, then spin_node with a "node" whose
#: constructor generates on a worker thread (as t2a_ros.run.LatestWork does), the default model's encoder twin
#: wrapped to look
NODE_PROCESS = """
import json, threading
import scipy.linalg
from threadpoolctl import threadpool_info, threadpool_limits
from t2a_model import Text2Action
from t2a_ros.run import spin_node

def blas():
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

model = Text2Action.load()
enc, seen, enc_seen = model._fast[0], [], []

def looking(*a, **kw):
    enc_seen.append(blas())
    return enc(*a, **kw)

model._fast = (looking, model._fast[1])

def work():
    seen.append(blas())
    model.generate("a man walks", 2, seed=0)

def factory():
    t = threading.Thread(target=work)
    t.start()
    t.join(60)
    raise SystemExit(7)

with threadpool_limits(limits=2, user_api="blas"):
    before = blas()
    code = spin_node(factory)
    after = blas()
print(json.dumps(dict(before=before, code=code, seen=seen, enc=enc_seen, after=after)))
"""


def test_the_nodes_work_threads_run_with_one_blas_thread():
    """The nodes generate and retarget on worker threads (t2a_ros.run.LatestWork), where OpenBLAS ignores a
    thread count set by the worker once the main thread has set one (as the caller here did): the nodes'
    entry point, spin_node, limits the whole process from the main thread, and gives the setting back. In a
    process of its own, as a node runs (spin_node initialises rclpy, which this test session may hold)."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", NODE_PROCESS], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if set(r["before"]) != {2}:
        pytest.skip(f"cannot give NumPy's and SciPy's BLAS 2 threads here: {r['before']}")
    assert r["code"] == 7
    assert [set(s) for s in r["seen"]] == [{1}] and [set(s) for s in r["enc"]] == [{1}], (r["seen"], r["enc"])
    assert set(r["after"]) == {2}  # the caller's setting is back after the node
