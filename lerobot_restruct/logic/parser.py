"""Parse LTLf formulas in the standard syntax or in the paper's VLM syntax, into one AST.

Standard syntax (as in Spot / ltlf2dfa):
    atoms       identifiers ``[A-Za-z_][A-Za-z0-9_]*`` that are not keywords
    constants   ``true`` ``false``
    unary       ``!`` ``~`` (not), ``X`` or ``X[!]`` (strong next), ``WX`` (weak next), ``F``, ``G``
    binary      ``U`` ``R`` ``W`` | ``&`` ``&&`` | ``|`` ``||`` | ``->`` ``=>`` | ``<->`` ``<=>``
Precedence, tightest first: unary > ``U R W`` (right associative) > ``&`` > ``|`` >
``->`` (right associative) > ``<->``; ``&``, ``|`` and ``<->`` associate to the left.
So ``!a U b & c -> d`` is ``(((!a) U b) & c) -> d``. A keyword needs a space or a
parenthesis after it: ``Fa`` is the proposition ``Fa``, ``F a`` and ``F(a)`` are ``F a``.

VLM syntax (the paper's "LTL Translation Query", appendix): operators are words
joined to their operands by underscores, grouped with parentheses:
``not_X``, ``G_X``, ``F_X``, ``X_U_Y``, ``X_to_Y`` (implies), ``X_and_Y``, ``X_or_Y``;
``G(...)``, ``F(...)``, ``not(...)`` without the underscore are the same operators.
Beyond the paper, so that every formula can be written: ``X_`` (strong next),
``WX_`` (weak next), ``_R_``, ``_W_``, ``_iff_``, ``true``, ``false``.
The precedence is the standard one (unary tightest), so ``not_c1_U_c3`` is
``(!c1) U c3`` as in the paper's third example, and ``G_c1_to_c2`` is
``(G c1) -> c2``; write ``G(c1_to_c2)`` for the other reading.

Tokenising the VLM syntax: a run of ``[A-Za-z0-9_]`` is split at its underscores
into parts. Reading the parts left to right:
  1. with an ``alphabet``, the longest run of parts that spells a proposition of
     the alphabet (``c3_1``, ``red_on_green``, even ``hand_to_mouth``) is one atom;
  2. otherwise a part that is an operator word (``not G F X WX U R W to and or iff``
     or ``true``/``false``) is that operator;
  3. otherwise the maximal run of parts that are not operator words is one atom
     (``c3_1`` and ``red_on_green`` need no alphabet; ``hand_to_mouth`` does).
Empty parts (``)_and_(``, doubled underscores) only separate.

``syntax="auto"`` reads the VLM syntax when the text has none of the standard
operator characters ``! ~ & | - < > = [`` and has a VLM operator form: an
operator word joined by an underscore (``G_``, ``_and_``, ...) or a bare
``not``, ``to``, ``and``, ``or``, ``iff``; runs that spell an alphabet
proposition do not count. Otherwise it reads the standard syntax.

Errors: ``LTLfParseError`` (a ``ValueError``) with ``position`` and ``expected``;
``UnknownPropositionError`` when an ``alphabet`` is given and an atom is not in it.
Nothing else is raised for any input text.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from . import ast as A
from .errors import LTLfParseError, UnknownPropositionError

ParseSyntax = Literal["auto", "standard", "vlm"]

# Limits that keep the recursive-descent parser (and every recursive consumer of
# the AST) far from Python's recursion limit on adversarial input.
MAX_PAREN_DEPTH = 64
MAX_FORMULA_DEPTH = 200

_UNARY = {"not": A.Not, "X": A.Next, "WX": A.WeakNext, "F": A.Eventually, "G": A.Always}
_BINARY = {
    "and": A.And,
    "or": A.Or,
    "implies": A.Implies,
    "iff": A.Iff,
    "U": A.Until,
    "R": A.Release,
    "W": A.WeakUntil,
}
_VLM_BINARY_NAME = {"U": "U", "R": "R", "W": "W", "to": "implies", "and": "and", "or": "or", "iff": "iff"}
# The binary operators by precedence, loosest first: (operator names, right associative); see the module docstring.
_PRECEDENCE: tuple[tuple[frozenset[str], bool], ...] = (
    (frozenset({"iff"}), False),
    (frozenset({"implies"}), True),
    (frozenset({"or"}), False),
    (frozenset({"and"}), False),
    (frozenset({"U", "R", "W"}), True),
)
_EXPECT_OPERAND = "a proposition, 'true', 'false', a unary operator or '('"


@dataclass(frozen=True)
class _Token:
    kind: str  # "atom" | "const" | "unary" | "binary" | "(" | ")" | "eof"
    value: str  # atom name, "true"/"false", operator name
    pos: int
    text: str  # as written, for error messages


def _found(tok: _Token) -> str:
    return "end of input" if tok.kind == "eof" else repr(tok.text)


# ---------------------------------------------------------------------------
# Lexers
# The standard syntax's symbols as (spelling, token kind, token value), tried in this order: a spelling comes
# before the shorter ones it starts with ("<->" before "->", "&&" before "&").
_STD_SYMBOLS = [
    (spelling, kind, value)
    for spellings, kind, value in (
        (("<->", "<=>"), "binary", "iff"),
        (("->", "=>"), "binary", "implies"),
        (("&&", "&"), "binary", "and"),
        (("||", "|"), "binary", "or"),
        (("!", "~"), "unary", "not"),
        (("(",), "(", "("),
        ((")",), ")", ")"),
    )
    for spelling in spellings
]
# The standard syntax's keywords: each is its own token value.
_STD_WORDS = {
    **{word: ("unary", word) for word in ("X", "WX", "F", "G")},
    **{word: ("binary", word) for word in ("U", "R", "W")},
    **{word: ("const", word) for word in ("true", "false")},
}
assert set(_STD_WORDS) == A.STANDARD_KEYWORDS


def _scan(text: str, read: Callable[[str, int], tuple[list[_Token], int]]) -> list[_Token]:
    """The tokens of ``text``, then ``eof``: whitespace is skipped, ``read(text, i)`` gives the tokens that start
    at ``i`` and where they end (the two syntaxes differ only in ``read``)."""
    tokens: list[_Token] = []
    i, n = 0, len(text)
    while i < n:
        if text[i].isspace():
            i += 1
            continue
        found, i = read(text, i)
        tokens.extend(found)
    tokens.append(_Token("eof", "", n, ""))
    return tokens


def _lex_standard(text: str) -> list[_Token]:
    return _scan(text, _read_standard)


def _read_standard(text: str, i: int) -> tuple[list[_Token], int]:
    m = A.IDENTIFIER.match(text, i)
    if m:
        word = m.group()
        if word == "X" and text.startswith("[!]", m.end()):
            return [_Token("unary", "X", i, "X[!]")], m.end() + 3
        kind, value = _STD_WORDS.get(word, ("atom", word))
        return [_Token(kind, value, i, word)], m.end()
    for sym, kind, value in _STD_SYMBOLS:
        if text.startswith(sym, i):
            return [_Token(kind, value, i, sym)], i + len(sym)
    ch = text[i]
    hint = "a proposition name cannot start with a digit" if ch.isdigit() else None
    raise LTLfParseError(text, i, "a proposition, an operator or a parenthesis", repr(ch), hint)


_WORD_RUN = re.compile(r"[A-Za-z0-9_]+")


def _lex_vlm(text: str, alphabet: frozenset[str]) -> list[_Token]:
    def read(text: str, i: int) -> tuple[list[_Token], int]:
        ch = text[i]
        if ch in "()":
            return [_Token(ch, ch, i, ch)], i + 1
        m = _WORD_RUN.match(text, i)
        if not m:
            raise LTLfParseError(text, i, "a proposition, an operator word joined by '_', or a parenthesis", repr(ch))
        return _lex_vlm_run(text, m.start(), m.end(), alphabet), m.end()

    return _scan(text, read)


def _lex_vlm_run(text: str, start: int, end: int, alphabet: frozenset[str]) -> list[_Token]:
    """Tokens of one underscore-joined run (see the module docstring for the rule)."""
    parts = [(m.start(), m.end()) for m in re.finditer(r"[A-Za-z0-9]+", text[start:end])]
    parts = [(start + a, start + b) for a, b in parts]
    out: list[_Token] = []
    k = 0
    while k < len(parts):
        if alphabet:
            # Rule 1: the longest run of parts that spells an alphabet proposition.
            best = -1
            for m in range(k, len(parts)):
                if text[parts[k][0] : parts[m][1]] in alphabet:
                    best = m
            if best >= 0:
                name = text[parts[k][0] : parts[best][1]]
                out.append(_Token("atom", name, parts[k][0], name))
                k = best + 1
                continue
        word = text[parts[k][0] : parts[k][1]]
        if word in A.VLM_PREFIX:
            out.append(_Token("unary", word, parts[k][0], word))
            k += 1
        elif word in A.VLM_INFIX:
            out.append(_Token("binary", _VLM_BINARY_NAME[word], parts[k][0], word))
            k += 1
        elif word in ("true", "false"):
            out.append(_Token("const", word, parts[k][0], word))
            k += 1
        else:
            m = k
            while m + 1 < len(parts) and text[parts[m + 1][0] : parts[m + 1][1]] not in A.VLM_KEYWORDS:
                m += 1
            name = text[parts[k][0] : parts[m][1]]
            if not A.IDENTIFIER.fullmatch(name):
                raise LTLfParseError(
                    text, parts[k][0], "a proposition", repr(name), "a proposition name cannot start with a digit"
                )
            out.append(_Token("atom", name, parts[k][0], name))
            k = m + 1
    return out


_STANDARD_CHARS = re.compile(r"[!~&|<>=\[\-]")


def looks_like_vlm(text: str, alphabet: Sequence[str] | None = None) -> bool:
    """Whether ``syntax="auto"`` reads ``text`` in the VLM syntax (rule in the module docstring)."""
    if _STANDARD_CHARS.search(text):
        return False
    known = frozenset(alphabet or ())
    operator_words = A.VLM_KEYWORDS - {"true", "false"}
    for m in _WORD_RUN.finditer(text):
        run = m.group()
        if run in known:
            continue
        if run in ("not", "to", "and", "or", "iff"):
            return True
        pieces = run.split("_")
        if len(pieces) > 1 and any(p in operator_words for p in pieces):
            return True
    return False


# ---------------------------------------------------------------------------
# Parser (one recursive-descent parser for the tokens of both syntaxes)
class _Parser:
    def __init__(self, text: str, tokens: list[_Token]) -> None:
        self.text = text
        self.tokens = tokens
        self.i = 0
        self.parens = 0

    @property
    def tok(self) -> _Token:
        return self.tokens[self.i]

    def error(self, expected: str, hint: str | None = None) -> LTLfParseError:
        return LTLfParseError(self.text, self.tok.pos, expected, _found(self.tok), hint)

    def parse(self) -> A.Formula:
        f = self.binary()
        if self.tok.kind != "eof":
            raise self.error("an operator or end of input", "unbalanced ')'" if self.tok.kind == ")" else None)
        return f

    def binary(self, level: int = 0) -> A.Formula:
        """The operators of ``_PRECEDENCE[level]`` over operands of the tighter levels; a loop within a level,
        so long chains do not recurse."""
        if level == len(_PRECEDENCE):
            return self.unary()
        names, right_associative = _PRECEDENCE[level]
        operands = [self.binary(level + 1)]
        ops: list[str] = []
        while self.tok.kind == "binary" and self.tok.value in names:
            ops.append(self.tok.value)
            self.i += 1
            operands.append(self.binary(level + 1))
        if right_associative:
            result = operands[-1]
            for op, f in zip(reversed(ops), reversed(operands[:-1]), strict=True):
                result = _BINARY[op](f, result)
            return result
        result = operands[0]
        for op, f in zip(ops, operands[1:], strict=True):
            result = _BINARY[op](result, f)
        return result

    def unary(self) -> A.Formula:
        ops: list[str] = []
        while self.tok.kind == "unary":  # a loop, not recursion: '!!!!...a' must not hit the recursion limit
            ops.append(self.tok.value)
            self.i += 1
        f = self.primary()
        for op in reversed(ops):
            f = _UNARY[op](f)
        return f

    def primary(self) -> A.Formula:
        tok = self.tok
        if tok.kind == "atom":
            self.i += 1
            return A.Atom(tok.value)
        if tok.kind == "const":
            self.i += 1
            return A.TRUE if tok.value == "true" else A.FALSE
        if tok.kind == "(":
            if self.parens >= MAX_PAREN_DEPTH:
                raise self.error(f"at most {MAX_PAREN_DEPTH} nested parentheses", "the formula is nested too deeply")
            self.parens += 1
            self.i += 1
            f = self.binary()
            if self.tok.kind != ")":
                raise self.error("')' or an operator")
            self.i += 1
            self.parens -= 1
            return f
        hint = None
        if tok.kind == "binary":
            hint = f"{tok.text!r} needs an operand on its left"
        elif tok.kind == ")":
            hint = "empty parentheses or a missing operand"
        raise self.error(_EXPECT_OPERAND, hint)


def parse(text: str, syntax: ParseSyntax = "auto", alphabet: Sequence[str] | None = None) -> A.Formula:
    """Parse an LTLf formula.

    Args:
        text: the formula, in the standard or the VLM syntax (see the module docstring).
        syntax: ``"standard"``, ``"vlm"``, or ``"auto"`` to pick by the rule above.
        alphabet: the valid proposition names. When given, every atom must be one of
            them, and in the VLM syntax they disambiguate names that contain underscores.

    Raises:
        LTLfParseError: the text is not a formula (``.position``, ``.expected``).
        UnknownPropositionError: ``alphabet`` is given and the formula names something else.
    """
    if not isinstance(text, str):
        raise TypeError(f"parse() needs the formula as a str, got {type(text).__name__}")
    if syntax not in ("auto", "standard", "vlm"):
        raise ValueError(f"syntax must be 'auto', 'standard' or 'vlm', got {syntax!r}")
    known = frozenset(alphabet) if alphabet is not None else frozenset()
    if syntax == "auto":
        syntax = "vlm" if looks_like_vlm(text, alphabet) else "standard"
    tokens = _lex_vlm(text, known) if syntax == "vlm" else _lex_standard(text)
    if len(tokens) == 1:
        raise LTLfParseError(text, len(text), "a formula", "end of input", "the text is empty")
    try:
        formula = _Parser(text, tokens).parse()
    except LTLfParseError:
        # ``F_a_and_!b`` fails to parse because of the mix: name the mix, not the symptom.
        mixed = [t.value for t in tokens if t.kind == "atom" and syntax == "standard" and _reads_as_vlm(t.value, known)]
        if mixed and alphabet is not None:
            raise _mixed_syntax_error(text, tokens, mixed[0], alphabet) from None
        raise
    d = A.depth(formula)
    if d > MAX_FORMULA_DEPTH:
        run, op, pos = _longest_operator_run(tokens)
        if run + 1 > MAX_FORMULA_DEPTH // 2:
            # A flat chain ``a & b & ...`` is not nested by the writer, only in the tree: say what is too big.
            raise LTLfParseError(
                text, pos, f"a formula at most {MAX_FORMULA_DEPTH} operators deep once parsed",
                f"too many terms: {run + 1} joined by {op!r} ({d} deep)",
                f"the formula is too long ({len(text)} characters), not nested by hand: a chain of n terms is "
                "n - 1 operators deep; split it into smaller formulas, or write each repeated term once",
            )
        raise LTLfParseError(
            text, 0, f"a formula nested at most {MAX_FORMULA_DEPTH} operators deep", f"depth {d}",
            "split it into smaller formulas",
        )
    if alphabet is not None:
        unknown = A.atoms(formula) - known
        mixed = sorted(a for a in unknown if _reads_as_vlm(a, known))
        if mixed and syntax == "standard":
            raise _mixed_syntax_error(text, tokens, mixed[0], alphabet)
        if unknown:
            raise UnknownPropositionError(unknown, alphabet)
    return formula


def _longest_operator_run(tokens: list[_Token]) -> tuple[int, str, int]:
    """The longest run of one binary operator at one parenthesis level: ``(count, as written, position)``."""
    best = (0, "", 0)
    runs: list[tuple[str, int, int]] = [("", 0, 0)]  # per open parenthesis: (operator, count, start position)
    for tok in tokens:
        if tok.kind == "(":
            runs.append(("", 0, 0))
        elif tok.kind == ")" and len(runs) > 1:
            runs.pop()
        elif tok.kind == "binary":
            op, count, start = runs[-1]
            runs[-1] = (tok.value, count + 1, start) if op == tok.value else (tok.value, 1, tok.pos)
            if runs[-1][1] > best[0]:
                best = (runs[-1][1], tok.text, runs[-1][2])
    return best


def _reads_as_vlm(atom: str, known: frozenset[str]) -> bool:
    """Whether a standard-syntax atom is VLM syntax over ``known``: operator words and known propositions only.

    ``F_red_on_green`` is (``F``, ``red_on_green``); ``hand_to_mouth`` over another alphabet is not (``hand``
    and ``mouth`` are no propositions), so it stays an unknown proposition.
    """
    try:
        tokens = _lex_vlm(atom, known)
    except LTLfParseError:
        return False
    names = [t.value for t in tokens if t.kind == "atom"]
    return any(t.kind in ("unary", "binary") for t in tokens) and all(n in known for n in names)


def _mixed_syntax_error(text: str, tokens: list[_Token], atom: str, alphabet: Sequence[str]) -> LTLfParseError:
    """``F_red_on_green & G(...)``: a VLM-syntax run inside a standard-syntax formula, read as one proposition."""
    pos = next((t.pos for t in tokens if t.kind == "atom" and t.value == atom), 0)
    try:
        rewrite = f"; write {atom!r} as {str(parse(atom, 'vlm', alphabet))!r}"
    except ValueError:
        rewrite = ""
    return LTLfParseError(
        text, pos, "one syntax for the whole formula", repr(atom) if len(atom) <= 60 else f"{atom[:60]!r}...",
        "two syntaxes are mixed: this is the paper's VLM syntax (operator words joined by '_': F_, G_, not_, _and_, "
        f"_U_) inside a formula that uses the standard operators (! & | -> F G U){rewrite}",
    )
