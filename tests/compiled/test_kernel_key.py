"""What the compiled step's cache key sees, the gate on AOTInductor's internals, and the eager
fallback said before anything runs."""

import pytest
import torch

from torch_nnosc.compiled import _aoti_internals, kernel
from torch_nnosc.compiled.kernel import Kernel, _syntax_digest, availability, code_key


def test_a_docstring_or_comment_edit_keeps_the_digest_and_a_code_edit_changes_it():
    source = 'def f(x):\n    """Doc."""\n    return x + 1  # one\n'
    docs = 'def f(x):\n    """Another docstring, longer."""\n    # a comment\n    return x + 1\n'
    code = 'def f(x):\n    """Doc."""\n    return x + 2\n'
    assert _syntax_digest(source) == _syntax_digest(docs)
    assert _syntax_digest(source) != _syntax_digest(code)


def test_the_key_sees_the_compiler_and_inductor_flags(monkeypatch):
    before = code_key()
    monkeypatch.setenv("TORCHINDUCTOR_SIMDLEN", "256")
    assert code_key() != before
    monkeypatch.delenv("TORCHINDUCTOR_SIMDLEN")
    assert code_key() == before
    monkeypatch.setattr(kernel, "compiler", lambda: ("/opt/other/g++", "g++ (other) 99.0"))
    assert code_key() != before


def test_the_key_hashes_the_traced_subpackages_not_the_cli(monkeypatch):
    """Every module the step is traced from is in the key (all of model/, control/, compiled/)."""
    files = []
    real = kernel._syntax_digest
    monkeypatch.setattr(kernel, "_syntax_digest", lambda s: files.append(s) or real(s))
    kernel._traced_source_digest.cache_clear()
    try:
        kernel._traced_source_digest()
    finally:
        kernel._traced_source_digest.cache_clear()
    joined = "\n".join(files)
    assert "class NNObserverController" in joined and "def observer_laws_eq71_78" in joined
    assert "def forward_kinematics" in joined and "def step_decompositions" in joined
    assert "def cmd_train" not in joined and "class TensorBoardLogger" not in joined


def test_the_internals_are_used_only_on_a_tested_torch(monkeypatch):
    used, why = _aoti_internals.status()
    used_here = used
    assert used == (".".join(torch.__version__.split(".")[:2]) in _aoti_internals.TESTED_TORCH), why
    monkeypatch.setattr(torch, "__version__", "99.1.0")
    used, why = _aoti_internals.status()
    assert not used and "99.1.0 is not a tested release" in why
    monkeypatch.undo()
    for off in ("0", "off", "False", "no", "nonsense"):
        monkeypatch.setenv("TORCH_NNOSC_AOTI_INTERNALS", off)
        assert _aoti_internals.status() == (False, f"off (TORCH_NNOSC_AOTI_INTERNALS={off.lower()})")
    monkeypatch.setenv("TORCH_NNOSC_AOTI_INTERNALS", "runner")  # one of the two alone, to measure it
    assert not _aoti_internals.status("stack")[0] and _aoti_internals.status("runner")[0] == used_here


def test_no_compiler_is_said_at_construction_and_the_step_runs_eagerly(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    monkeypatch.setenv("CXX", "no-such-compiler-here")
    kernel.compiler.cache_clear()
    try:
        ok, why = availability("cpu")
        assert not ok and "'no-such-compiler-here' is not on PATH" in why
        module = torch.nn.Identity()
        with pytest.warns(RuntimeWarning, match="runs eagerly .*no-such-compiler-here"):
            k = Kernel(module, "no-compiler", compile=True)
        assert not k.compiled and "no-such-compiler-here" in k.failed
        x = torch.ones(2)
        assert torch.equal(k(0, x), x)
        assert not list(tmp_path.rglob("*.pt2"))
    finally:
        kernel.compiler.cache_clear()
