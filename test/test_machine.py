"""Nothing may depend on which CPU a session, CI or a user gets: machine code compiled and cached on
one CPU must never be run on another."""

import llvmlite.binding as ll
import numba.core.codegen

from baxter_sim import ik
from baxter_sim.ik import BoneIK
from baxter_sim.robot import Baxter


def test_numba_cache_of_the_ik_is_keyed_by_this_cpu():
    """The IK's kernels are compiled with ``cache=True`` for the host CPU (its instruction set); numba files
    each cached kernel under the CPU's name and features, so a cache written on a Sapphire Rapids (AVX-512)
    is not loaded on an AMD EPYC (AVX2): that machine compiles its own, beside it."""
    BoneIK(Baxter())  # compiles or loads the kernels
    for kernel in (ik._solve, ik._arm_kinematics):
        assert kernel.signatures, f"{kernel.__name__} was not compiled"
        key = kernel._cache._index_key(kernel.signatures[0], kernel.targetctx.codegen())
        triple, cpu, features = key[1]
        assert cpu == ll.get_host_cpu_name() and cpu, key[1]
        assert features == numba.core.codegen.get_host_cpu_features(), key[1]
