"""The quicker debug-line wrapping of Taichi's AST builder (runtime.OneLineWrapper):
the same lists as textwrap.TextWrapper for every text, and Taichi's own error messages
still point at the offending source line."""

import random
import textwrap
from pathlib import Path

import pytest

from adp_ti.evaluation.runtime import OneLineWrapper

REPO = Path(__file__).resolve().parents[1]


def _taichi_hints(line: str):
    """Caret hints the way Taichi's get_pos_info pads them under a source line."""
    out = []
    for c0 in range(0, len(line) + 1, 7):
        for n in (1, 5, len(line)):
            hint = " " * c0 + "^" * n
            out.append(hint + " " * (len(line) - len(hint)))
    return out


def _texts():
    texts = ["", " ", "   ", "a", " a", "a ", "  a  b  ", "x" * 80, "x" * 81, " " * 79 + "y",
             "y" + " " * 85, "a-b-c " * 14, "\tindented", "tab\tinside", "trailing\t", "a\r",
             "non\u00a0breaking", "sentence.  Two spaces.  ", "^" * 120, " " * 40 + "^" * 60]
    for path in sorted((REPO / "kernels").glob("*.py")):
        for line in path.read_text().splitlines():
            texts.append(line)
            texts.extend(_taichi_hints(line))
    rng = random.Random(0)
    alphabet = " ab-^.,\t()_"
    for _ in range(4000):
        texts.append("".join(rng.choice(alphabet) for _ in range(rng.randint(0, 120))))
    return texts


def test_one_line_wrapper_gives_textwraps_lists_for_every_text():
    texts = _texts()
    assert len(texts) > 10_000
    fast, plain = OneLineWrapper(width=80), textwrap.TextWrapper(width=80)
    bad = [t for t in texts if fast.wrap(t) != plain.wrap(t)]
    assert not bad, bad[:5]
    # other settings go through TextWrapper's own path
    for kw in (dict(width=20), dict(width=80, initial_indent="> "), dict(width=80, max_lines=1),
               dict(width=80, drop_whitespace=False), dict(width=80, fix_sentence_endings=True)):
        f, p = OneLineWrapper(**kw), textwrap.TextWrapper(**kw)
        assert [f.wrap(t) for t in texts[:3000]] == [p.wrap(t) for t in texts[:3000]], kw


def test_the_short_cut_skips_the_chunking(monkeypatch):
    """A fitting line never reaches TextWrapper's chunking; a long one does (so the
    test above compares both paths)."""
    calls = []
    real = textwrap.TextWrapper._split_chunks
    monkeypatch.setattr(textwrap.TextWrapper, "_split_chunks",
                        lambda self, text: calls.append(text) or real(self, text))
    w = OneLineWrapper(width=80)
    assert w.wrap("    value = func_step_cost(a, b)  ") == ["    value = func_step_cost(a, b)"]
    assert calls == []
    w.wrap("x " * 60)
    assert len(calls) == 1


def test_taichi_builds_with_it_and_still_points_at_the_line():
    pytest.importorskip("taichi")
    from adp_ti.evaluation import runtime

    ti = runtime.ensure_initialised()
    from taichi.lang.ast import ast_transformer_utils as atu

    assert atu.TextWrapper is OneLineWrapper
    assert runtime._quicker_debug_info()  # idempotent

    @ti.kernel
    def uses_an_undefined_name() -> ti.f32:
        return 1.0 + not_defined_anywhere  # noqa: F821

    with pytest.raises(Exception) as err:
        uses_an_undefined_name()
    msg = str(err.value)
    assert "not_defined_anywhere" in msg
    assert "return 1.0 + not_defined_anywhere" in msg and "^" in msg
    assert "test_runtime_wrap.py" in msg
