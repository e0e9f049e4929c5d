import io
import pickle

import numpy as np
import pytest

from imap_rl.envs.victims.safe_pickle import Inert, RestrictedUnpickler, restricted_loads
from imap_rl.errors import ImapError


def _pickle_naming(module: str, name: str) -> bytes:
    # A protocol-2 pickle that calls module.name("echo pwned"); built by hand, never loaded by plain pickle.
    return b"\x80\x02c" + f"{module}\n{name}\n".encode() + b"X\x0a\x00\x00\x00echo pwnedq\x00\x85q\x01Rq\x02."


def test_forbidden_global_is_named_in_the_error():
    with pytest.raises(ImapError, match="forbidden global 'os.system'"):
        restricted_loads(_pickle_naming("os", "system"))
    with pytest.raises(ImapError, match="forbidden global 'builtins.eval'"):
        restricted_loads(_pickle_naming("builtins", "eval"))


def test_numpy_arrays_round_trip_under_numpy2():
    arr = np.arange(12, dtype=np.float32).reshape(3, 4)
    out = restricted_loads(pickle.dumps(arr, protocol=3))
    np.testing.assert_array_equal(out, arr)


class Legacy:  # pickled under a dead module name that must map to Inert
    def __init__(self):
        self.weights = [1, 2]


def test_inert_prefix_records_state_only(monkeypatch):
    import sys
    import types

    mod = types.ModuleType("policy_gradients.torch_utils")
    mod.Legacy = Legacy
    monkeypatch.setitem(sys.modules, "policy_gradients", types.ModuleType("policy_gradients"))
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setattr(Legacy, "__module__", mod.__name__)
    data = pickle.dumps(Legacy(), protocol=2)
    obj = RestrictedUnpickler(io.BytesIO(data), inert_prefixes=("policy_gradients",)).load()
    assert isinstance(obj, Inert) and obj.get("weights") == [1, 2]
    with pytest.raises(ImapError, match="forbidden global 'policy_gradients"):
        restricted_loads(data)  # not allowed without the prefix


def test_truncated_pickle_is_a_clear_error():
    with pytest.raises(ImapError, match="cannot unpickle"):
        restricted_loads(pickle.dumps(np.zeros(3), protocol=3)[:20])
