"""Step planner: CLAP-style task decomposition with short-term memory.

From the task instruction and the memory of completed step instructions the planner predicts the
next step instruction, or that the task is done. A step is a *template* from a vocabulary induced
from the training plans (``"grasp the {}"``, ``"put it in {}"``, ``"pull {} handle"`` …, and DONE)
plus a *pointer*: a start/end span over the instruction's words that fills the slot. Rendering is
``template`` with the span's words, so the planner can name objects it never saw in training.

Model: one text encoder (:mod:`clapmpc.coarse.text`) encodes the instruction and the joined memory;
a fusion transformer runs over ``[CLS; instruction words; memory words]`` with segment embeddings
(instruction / earlier steps / last step) and exact-match features (does this word occur on the
other side, as in reading-comprehension readers). The CLS state classifies the template; the
template's embedding queries the instruction words for the span's start and end.

Labels come from the data only: :func:`induce_templates` splits every step text of the training
plans at every span that also occurs in its instruction and keeps, per step, the split shared by
the most training steps. No rule looks at instructions at prediction time.
"""

from __future__ import annotations

import json
import math
import random
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn
from torch.nn import functional as F

from clapmpc.coarse.plan_augment import Task, compose_tasks, coordinate, find_phrase, pseudo_word, replace_phrase
from clapmpc.coarse.text import TextConfig, build_text_encoder, tokenize
from clapmpc.data.reader import demo_names, open_demos
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.schema import demo as S

DONE = "<done>"
SLOT = "{}"
RETRACT_TEXT = "move back"
MEMORY_SEPARATOR = " ; "
IGNORE = -100
CONJUNCTION = " and "


@dataclass(frozen=True)
class StepExample:
    """One supervised decision of the planner.

    Attributes:
        instruction: the task instruction.
        memory: completed plan steps, oldest first (retracts excluded).
        target: the next step text, or None when the task is done.
        task: task family of the demonstration ("" when unknown).
        level: level of the demonstration ("L1" …).
        demo: ``"<file>:<demo>"`` it came from.
        plan: the demonstration's whole plan (used by the training augmentations).
    """

    instruction: str
    memory: tuple[str, ...]
    target: str | None
    task: str = ""
    level: str = ""
    demo: str = ""
    plan: tuple[str, ...] = ()


def normalize(text: str) -> str:
    """Text as the planner writes it: lower-case words joined by single spaces."""
    return " ".join(tokenize(text))


def is_retract(step_text: str, referred: str) -> bool:
    """Whether a key frame is a retract inserted by the runtime rather than a plan step."""
    return normalize(step_text) == RETRACT_TEXT or referred == ""


def step_examples(paths: Iterable[str | Path], successes_only: bool = True) -> list[StepExample]:
    """Planner examples of demonstration files, read from attributes only (no images).

    Every plan step gives (instruction, memory) → step text (consecutive key frames of one step, as
    the arcs of a door pull, count once); each successful demonstration also gives
    (instruction, full plan) → done.

    Raises:
        DatasetError: a file is missing, not of the schema, or a key frame lacks intent attributes.
    """
    out: list[StepExample] = []
    for path in paths:
        with open_demos(path) as f:
            for name in demo_names(f):
                demo = f[S.DATA][name]
                success = bool(demo.attrs.get("success", False))
                if successes_only and not success:
                    continue
                try:
                    instruction = str(demo.attrs["instruction"])
                    task, level = str(demo.attrs.get("task", "")), str(demo.attrs.get("level", ""))
                    steps: list[tuple[tuple[str, ...], str]] = []
                    for k in sorted(demo[S.KEYFRAMES], key=int):
                        attrs = demo[S.KEYFRAMES][k][S.INTENT].attrs
                        text, referred = str(attrs["step_text"]), str(attrs["referred"])
                        if is_retract(text, referred):
                            continue
                        memory = tuple(m for m in json.loads(attrs["memory"]) if normalize(m) != RETRACT_TEXT)
                        if not steps or steps[-1] != (memory, text):  # one step may span several key frames
                            steps.append((memory, text))
                except (KeyError, ValueError) as exc:
                    raise DatasetError(f"{path}: {name} lacks planner attributes ({exc})") from None
                plan = (*steps[-1][0], steps[-1][1]) if steps else ()
                where = f"{path}:{name}"
                out.extend(StepExample(instruction, m, t, task, level, where, plan) for m, t in steps)
                if success:
                    out.append(StepExample(instruction, plan, None, task, level, where, plan))
    return out


def demo_plans(examples: Iterable[StepExample]) -> list[tuple[StepExample, tuple[str, ...]]]:
    """The whole plan of each demonstration: its done example and the plan (= its memory)."""
    return [(e, e.memory) for e in examples if e.target is None]


# ---------------------------------------------------------------- templates and spans


def _splits(step: list[str], instruction: list[str]) -> list[tuple[str, int, int]]:
    """Every (template, start, end) that renders ``step`` from a span of ``instruction`` (end inclusive)."""
    out = [(" ".join(step), IGNORE, IGNORE)]  # no slot
    for i in range(len(step)):
        for j in range(i + 1, len(step) + 1):
            if j - i == len(step):
                continue  # a template needs at least one literal word
            start = find_phrase(instruction, step[i:j])
            if start >= 0:
                out.append((" ".join([*step[:i], SLOT, *step[j:]]), start, start + j - i - 1))
    return out


def induce_templates(examples: Iterable[StepExample], max_tokens: int = 64) -> tuple[str, ...]:
    """Template vocabulary of the training plans, DONE first, then by how many steps each explains.

    For each step, every split into (template, instruction span) is a candidate; a template's
    score is the number of training steps it explains. Each step is labelled by its best
    candidate (most steps, then fewest literal words, then alphabetical) and only the templates
    some step uses are kept, in that order (the order is how :func:`label_step` breaks ties).
    """
    cands: list[list[str]] = []
    counts: Counter[str] = Counter()
    for e in examples:
        if e.target is None:
            continue
        temps = sorted({t for t, _, _ in _splits(tokenize(e.target), tokenize(e.instruction)[:max_tokens])})
        cands.append(temps)
        counts.update(temps)

    def key(t: str) -> tuple[int, int, str]:
        return (-counts[t], len(t.split(" ")) - (SLOT in t.split(" ")), t)

    used = {min(c, key=key) for c in cands}
    return (DONE, *sorted(used, key=key))


def label_step(target: str | None, instruction: list[str], templates: Sequence[str]) -> tuple[int, int, int] | None:
    """(template index, span start, span end) of a target under a vocabulary; None if it has none.

    ``start``/``end`` are word indices into ``instruction`` (end inclusive), ``IGNORE`` without slot.
    """
    if target is None:
        return (templates.index(DONE), IGNORE, IGNORE)
    found = {t: (s, e) for t, s, e in reversed(_splits(tokenize(target), instruction))}
    for i, t in enumerate(templates):
        if t in found:
            return (i, *found[t])
    return None


def render(template: str, words: Sequence[str]) -> str:
    """Fill a template's slot with words."""
    return " ".join(" ".join(words) if w == SLOT else w for w in template.split(" "))


# ---------------------------------------------------------------- training augmentations


def decision(task: Task, k: int, like: StepExample) -> StepExample:
    """The ``k``-th decision of a task (instruction, plan): memory ``plan[:k]``, target ``plan[k]`` or done."""
    instruction, plan = task
    return StepExample(instruction, plan[:k], plan[k] if k < len(plan) else None, like.task, like.level, "", plan)


def compose(a: StepExample, b: StepExample, k: int) -> StepExample:
    """Two demonstrations as one task (``"<a> and <b>"``, plan of a then plan of b); its ``k``-th decision."""
    both = StepExample("", (), None, f"{a.task}+{b.task}", a.level)
    return decision((f"{a.instruction}{CONJUNCTION}{b.instruction}", (*a.plan, *b.plan)), k, both)


def substitute(e: StepExample, word: str, new: str) -> StepExample:
    """The example with every occurrence of the word ``word`` replaced by ``new`` (texts normalized)."""

    def sub(text: str) -> str:
        return replace_phrase(text, [word], [new])

    return StepExample(
        sub(e.instruction),
        tuple(sub(m) for m in e.memory),
        None if e.target is None else sub(e.target),
        e.task,
        e.level,
        e.demo,
        tuple(sub(m) for m in e.plan),
    )


# ---------------------------------------------------------------- model


@dataclass(frozen=True)
class StepPlannerConfig:
    """Configuration of the step planner; with the weights it is the whole checkpoint.

    Attributes:
        templates: step templates (DONE first), from :func:`induce_templates`.
        text: text encoder (instruction and memory share it); its ``max_tokens`` cuts both.
        layers: fusion transformer layers.
        heads: fusion attention heads.
        max_span: longest span the pointer may select [words].
        dropout: dropout of the fusion transformer.
        compose_prob: in training, chance that an example is replaced by a decision of a task
            composed from its demonstration (:mod:`clapmpc.coarse.plan_augment`): with another
            of the batch in sequence or with *after*, or by widening its referred phrase to two.
        coordinate_prob: share of the compositions that widen a phrase (coordination).
        bind_prob: share of the two-task compositions whose second task acts on the first's
            referred phrase, mentioned the second time as "it" or "inside".
        substitute_prob: in training, chance that a word shared by the instruction and the plan
            (not a template word) is replaced by a random letter string everywhere, so the pointer
            learns to copy by context rather than by word identity (:func:`substitute`).
    """

    templates: tuple[str, ...]
    text: TextConfig = field(default_factory=lambda: TextConfig(max_tokens=64))
    layers: int = 2
    heads: int = 4
    max_span: int = 6
    dropout: float = 0.1
    compose_prob: float = 0.5
    substitute_prob: float = 0.3
    coordinate_prob: float = 0.3
    bind_prob: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "templates", tuple(self.templates))
        if not self.templates or self.templates[0] != DONE:
            raise ConfigError(f"StepPlannerConfig.templates: expected {DONE!r} first, got {self.templates[:1]}")
        if len(set(self.templates)) != len(self.templates):
            raise ConfigError("StepPlannerConfig.templates: duplicate templates")
        for name in ("layers", "heads", "max_span"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"StepPlannerConfig.{name}: expected a positive integer, got {getattr(self, name)}")
        if self.text.dim % self.heads:
            raise ConfigError(f"StepPlannerConfig.heads: {self.heads} does not divide text.dim={self.text.dim}")
        for name in ("dropout", "compose_prob", "substitute_prob", "coordinate_prob", "bind_prob"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0 or (name == "dropout" and self.dropout == 1.0):
                raise ConfigError(f"StepPlannerConfig.{name}: expected a probability, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe dict."""
        return {
            "templates": list(self.templates),
            "text": self.text.to_dict(),
            "layers": self.layers,
            "heads": self.heads,
            "max_span": self.max_span,
            "dropout": self.dropout,
            "compose_prob": self.compose_prob,
            "substitute_prob": self.substitute_prob,
            "coordinate_prob": self.coordinate_prob,
            "bind_prob": self.bind_prob,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StepPlannerConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"StepPlannerConfig: unknown keys {unknown}; expected some of {sorted(known)}")
        if "templates" not in d:
            raise ConfigError("StepPlannerConfig: missing key 'templates'")
        kw = dict(d)
        kw["templates"] = tuple(kw["templates"])
        if "text" in kw:
            kw["text"] = TextConfig.from_dict(kw["text"])
        return cls(**kw)

    @classmethod
    def from_examples(cls, examples: Iterable[StepExample], **kw: Any) -> StepPlannerConfig:
        """A config whose templates are induced from training examples."""
        text = kw.get("text", TextConfig(max_tokens=64))
        return cls(templates=induce_templates(examples, text.max_tokens), **kw)


class StepPlanner(nn.Module):
    """Next step instruction (template + pointer span) from instruction and memory."""

    name: ClassVar[str] = "planner"
    config_class: ClassVar[type] = StepPlannerConfig

    def __init__(self, config: StepPlannerConfig):
        super().__init__()
        self.config = config
        d = config.text.dim
        self.text = build_text_encoder(config.text)
        self.cls = nn.Parameter(torch.randn(d) * 0.02)
        self.segment = nn.Embedding(3, d)  # instruction, earlier steps, last step
        self.match = nn.Embedding(2, d)  # exact-match feature: the word occurs on the other side
        layer = nn.TransformerEncoderLayer(
            d, config.heads, dim_feedforward=2 * d, dropout=config.dropout, batch_first=True, norm_first=True
        )
        self.fusion = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.template_head = nn.Linear(d, len(config.templates))
        self.template_embedding = nn.Embedding(len(config.templates), d)
        self.start_query = nn.Linear(d, d)
        self.end_query = nn.Linear(d, d)
        self.end_from_start = nn.Linear(d, d, bias=False)
        self._literals = {w for t in config.templates for w in t.split(" ")}
        self._phrase_cache: dict[tuple[str, tuple[str, ...]], tuple[tuple[str, ...], ...]] = {}

    @property
    def device(self) -> torch.device:
        """Device of the weights."""
        return self.cls.device

    # ------------------------------------------------------------ batches

    def augment(self, examples: Sequence[StepExample], rng: random.Random) -> list[StepExample]:
        """Training augmentations: composed tasks and word substitutions (see the config)."""
        cfg = self.config
        with_plan = [e for e in examples if e.plan]
        pool = [p for e in with_plan for p in self.phrases(e) if p]
        out: list[StepExample] = []
        for e in examples:
            if e.plan and rng.random() < cfg.compose_prob:
                task: Task | None = None
                if rng.random() < cfg.coordinate_prob:
                    task = coordinate((e.instruction, e.plan), self.phrases(e), pool, rng)
                if task is None:
                    other = rng.choice(with_plan)
                    a, b = (e, other) if rng.random() < 0.5 else (other, e)
                    ta, tb = (a.instruction, a.plan), (b.instruction, b.plan)
                    task = compose_tasks(ta, self.phrases(a), tb, self.phrases(b), rng, cfg.bind_prob)
                e = decision(task, rng.randrange(len(task[1]) + 1), e)
            if rng.random() < cfg.substitute_prob:
                inst = set(tokenize(e.instruction))
                used = {w for t in (*e.memory, e.target or "") for w in tokenize(t)}
                shared = sorted((inst & used) - self._literals)
                if shared:
                    e = substitute(e, rng.choice(shared), pseudo_word(rng))
            out.append(e)
        return out

    def phrases(self, e: StepExample) -> tuple[tuple[str, ...], ...]:
        """The instruction words each plan step of a demonstration points at (empty: no slot)."""
        key = (e.instruction, e.plan)
        found = self._phrase_cache.get(key)
        if found is None:
            inst = tokenize(e.instruction)[: self.config.text.max_tokens]
            spans = []
            for step in e.plan:
                lab = label_step(step, inst, self.config.templates)
                spans.append(() if lab is None or lab[1] == IGNORE else tuple(inst[lab[1] : lab[2] + 1]))
            found = self._phrase_cache[key] = tuple(spans)
        return found

    def make_batch(self, examples: Sequence[StepExample]) -> dict[str, Any]:
        """Texts, exact-match features and labels of examples (targets outside the vocabulary get IGNORE).

        In training mode the examples are first augmented (:meth:`augment`, drawing from torch's RNG).
        """
        if self.training and (self.config.compose_prob > 0 or self.config.substitute_prob > 0):
            examples = self.augment(examples, random.Random(int(torch.randint(2**62, ()).item())))
        cut = self.config.text.max_tokens
        inst_words = [tokenize(e.instruction)[:cut] for e in examples]
        # memory keeps its newest words when cut
        mem_words = [tokenize(MEMORY_SEPARATOR.join(e.memory))[-cut:] for e in examples]
        mem_texts = [" ".join(w) for w in mem_words]
        ti = max([len(w) for w in inst_words] + [1])
        tm = max([len(w) for w in mem_words] + [1])
        b = len(examples)
        inst_match = torch.zeros(b, ti, dtype=torch.long)
        mem_match = torch.zeros(b, tm, dtype=torch.long)
        mem_segment = torch.ones(b, tm, dtype=torch.long)
        for i, (iw, mw, e) in enumerate(zip(inst_words, mem_words, examples, strict=True)):
            iset, mset = set(iw), set(mw)
            inst_match[i, : len(iw)] = torch.tensor([w in mset for w in iw], dtype=torch.long)
            mem_match[i, : len(mw)] = torch.tensor([w in iset for w in mw], dtype=torch.long)
            if e.memory:
                mem_segment[i, max(0, len(mw) - len(tokenize(e.memory[-1]))) : len(mw)] = 2
        labels = [label_step(e.target, iw, self.config.templates) for e, iw in zip(examples, inst_words, strict=True)]
        lab = torch.tensor([x if x is not None else (IGNORE, IGNORE, IGNORE) for x in labels], dtype=torch.long)
        return {
            "instruction": [e.instruction for e in examples],
            "memory": mem_texts,
            "instruction_words": inst_words,
            "instruction_match": inst_match,
            "memory_match": mem_match,
            "memory_segment": mem_segment,
            "template": lab[:, 0].reshape(b),
            "start": lab[:, 1].reshape(b),
            "end": lab[:, 2].reshape(b),
        }

    # ------------------------------------------------------------ network

    def _encode(self, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """CLS state (B, D), instruction word states (B, Ti, D) and their mask (B, Ti)."""
        dev = self.device
        b = len(batch["instruction"])
        ti, tm = batch["instruction_match"].shape[1], batch["memory_match"].shape[1]
        f = self.text([*batch["instruction"], *batch["memory"]])  # one pass for both
        inst_mask, mem_mask = f.mask[:b, :ti], f.mask[b:, :tm]
        inst = f.words[:b, :ti] + self.segment.weight[0] + self.match(batch["instruction_match"].to(dev))
        mem = f.words[b:, :tm] + self.segment(batch["memory_segment"].to(dev))
        mem = mem + self.match(batch["memory_match"].to(dev))
        x = torch.cat([self.cls.expand(b, 1, -1), inst, mem], dim=1)
        mask = torch.cat([torch.ones(b, 1, dtype=torch.bool, device=dev), inst_mask, mem_mask], dim=1)
        h = self.norm(self.fusion(x, src_key_padding_mask=~mask))
        return h[:, 0], h[:, 1 : 1 + ti], inst_mask

    def _span_logits(
        self, cls: torch.Tensor, words: torch.Tensor, mask: torch.Tensor, template: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Start logits (B, T) and end logits given each start (B, T_start, T_end), end >= start."""
        q = cls + self.template_embedding(template.clamp(min=0))
        scale = 1.0 / math.sqrt(words.shape[-1])
        start = torch.einsum("bd,btd->bt", self.start_query(q), words) * scale
        end_q = self.end_query(q)[:, None, :] + self.end_from_start(words)  # (B, T_start, D)
        end = torch.einsum("bsd,btd->bst", end_q, words) * scale
        t = words.shape[1]
        i = torch.arange(t, device=words.device)
        ok = mask[:, None, :] & (i[None, :] >= i[:, None])[None]
        neg = torch.finfo(start.dtype).min
        return start.masked_fill(~mask, neg), end.masked_fill(~ok, neg)

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Loss (template CE + start/end CE, spans teacher-forced on the true template) and metrics."""
        dev = self.device
        template = batch["template"].to(dev)
        start, end = batch["start"].to(dev), batch["end"].to(dev)
        cls, words, mask = self._encode(batch)
        logits = self.template_head(cls)
        valid = template != IGNORE
        if not bool(valid.any()):
            zero = logits.sum() * 0.0
            return zero, {"loss": 0.0, "template_acc": 0.0, "span_acc": 0.0, "step_acc": 0.0, "labelled": 0.0}
        loss_t = F.cross_entropy(logits, template, ignore_index=IGNORE)
        s_log, e_log = self._span_logits(cls, words, mask, template)
        has_span = start != IGNORE
        if bool(has_span.any()):
            rows = e_log[has_span, start[has_span]]  # end logits given the true start
            loss_s = F.cross_entropy(s_log[has_span], start[has_span]) + F.cross_entropy(rows, end[has_span])
        else:
            loss_s = logits.sum() * 0.0
        loss = loss_t + loss_s
        with torch.no_grad():
            t_ok = logits.argmax(-1) == template
            e_given = e_log.gather(1, start.clamp(min=0)[:, None, None].expand(-1, 1, e_log.shape[2]))[:, 0]
            s_ok = (s_log.argmax(-1) == start) & (e_given.argmax(-1) == end)
            step_ok = t_ok & (s_ok | ~has_span)
            n_span = max(int(has_span.sum()), 1)
            metrics = {
                "loss": float(loss),
                "template_acc": float(t_ok[valid].float().mean()),
                "span_acc": float(s_ok[has_span].sum()) / n_span,
                "step_acc": float(step_ok[valid].float().mean()),
                "labelled": float(valid.float().mean()),
            }
        return loss, metrics

    # ------------------------------------------------------------ prediction

    @torch.no_grad()
    def predict_batch(self, instructions: Sequence[str], memories: Sequence[Sequence[str]]) -> list[str | None]:
        """Next step text (None = done) for each (instruction, memory) pair; retracts in memory are ignored."""
        was_training = self.training
        self.eval()
        exs = [
            StepExample(i, tuple(s for s in m if normalize(s) != RETRACT_TEXT), None)
            for i, m in zip(instructions, memories, strict=True)
        ]
        batch = self.make_batch(exs)
        cls, words, mask = self._encode(batch)
        template = self.template_head(cls).argmax(-1)
        s_log, e_log = self._span_logits(cls, words, mask, template)
        # best span with start <= end < start + max_span
        t = s_log.shape[1]
        pair = F.log_softmax(s_log, -1)[:, :, None] + F.log_softmax(e_log, -1)
        i = torch.arange(t, device=pair.device)
        ok = (i[None, :] >= i[:, None]) & (i[None, :] < i[:, None] + self.config.max_span)
        pair = pair.masked_fill(~ok[None], torch.finfo(pair.dtype).min)
        best = pair.reshape(len(exs), -1).argmax(-1)
        out: list[str | None] = []
        for b, k in enumerate(template.tolist()):
            name = self.config.templates[k]
            if name == DONE:
                out.append(None)
                continue
            s, e = divmod(int(best[b]), t)
            out.append(render(name, batch["instruction_words"][b][s : e + 1]))
        self.train(was_training)
        return out

    def predict(self, instruction: str, memory: Sequence[str]) -> str | None:
        """Next step text given the completed steps, or None when the task is done."""
        return self.predict_batch([instruction], [memory])[0]

    def rollout(self, instruction: str, max_steps: int = 12) -> list[str]:
        """The whole plan, feeding each predicted step back as memory (stops at done or ``max_steps``)."""
        plan: list[str] = []
        for _ in range(max_steps):
            step = self.predict(instruction, plan)
            if step is None:
                break
            plan.append(step)
        return plan


# ---------------------------------------------------------------- training and evaluation


def evaluate_step_planner(
    model: StepPlanner,
    examples: Sequence[StepExample],
    order: Callable[[list[str]], list[str]] | None = None,
) -> dict[str, Any]:
    """Next-step accuracy (true memory) and whole-plan exact match (own predictions as memory), per level.

    Args:
        model: the step planner.
        examples: the demonstrations' step examples.
        order: how the plan written is carried out (the learned planner's support order); with
            it, ``ordered_plan_acc`` is the whole-plan match of the plan as carried out.

    Returns:
        ``{level: {"step_acc", "steps", "plan_acc", "plans"[, "ordered_plan_acc"]}}`` plus ``"all"``
        over every example.
    """
    groups: dict[str, list[StepExample]] = {}
    for e in examples:
        groups.setdefault(e.level or "?", []).append(e)
    groups["all"] = list(examples)
    out: dict[str, Any] = {}
    for level, exs in sorted(groups.items()):
        preds = model.predict_batch([e.instruction for e in exs], [e.memory for e in exs]) if exs else []
        step_ok = [
            (p is None and e.target is None) or (p is not None and e.target is not None and p == normalize(e.target))
            for p, e in zip(preds, exs, strict=True)
        ]
        plans = [
            (model.rollout(e.instruction, len(plan) + 3), [normalize(s) for s in plan]) for e, plan in demo_plans(exs)
        ]
        plan_ok = [written == wanted for written, wanted in plans]
        out[level] = {
            "step_acc": sum(step_ok) / max(len(step_ok), 1),
            "steps": len(step_ok),
            "plan_acc": sum(plan_ok) / max(len(plan_ok), 1),
            "plans": len(plan_ok),
        }
        if order is not None:
            out[level]["ordered_plan_acc"] = sum(order(w) == t for w, t in plans) / max(len(plans), 1)
    return out


def fit_step_planner(
    train: Sequence[StepExample],
    val: Sequence[StepExample],
    steps: int,
    seed: int,
    progress: Callable[[int, dict[str, float]], None] | None = None,
    batch_size: int = 64,
    lr: float = 2e-3,
    config: StepPlannerConfig | None = None,
) -> tuple[StepPlanner, dict[str, Any]]:
    """Train a planner on ``train`` (templates induced from it) with AdamW and a cosine schedule.

    Returns:
        The model (eval mode) and ``{"train_s", "final": last batch metrics, "val": evaluation}``.
    """
    if not train:
        raise DatasetError("fit_step_planner: no training examples")
    torch.manual_seed(seed)
    cfg = config or StepPlannerConfig.from_examples(train)
    model = StepPlanner(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(steps, 1), pct_start=0.1)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    metrics: dict[str, float] = {}
    model.train()
    for step in range(steps):
        idx = torch.randint(len(train), (min(batch_size, len(train)),), generator=gen).tolist()
        loss, metrics = model(model.make_batch([train[i] for i in idx]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if progress is not None:
            progress(step, metrics)
    train_s = time.perf_counter() - t0
    model.eval()
    return model, {"train_s": train_s, "final": metrics, "val": evaluate_step_planner(model, val) if val else {}}


def main(argv: Sequence[str] | None = None) -> None:
    """Train on demonstration files and print per-level step and plan accuracy (JSON)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m clapmpc.coarse.step_planner", description=main.__doc__)
    p.add_argument("--train", nargs="+", required=True, help="L1 demonstration files (.h5)")
    p.add_argument("--test", nargs="*", default=[], help="held-out demonstration files (.h5)")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dim", type=int, default=64)
    p.add_argument("--layers", type=int, default=1)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--compose-prob", type=float, default=0.5)
    p.add_argument("--substitute-prob", type=float, default=0.3)
    p.add_argument("--coordinate-prob", type=float, default=0.3)
    p.add_argument("--bind-prob", type=float, default=0.5)
    p.add_argument("--holdout", type=float, default=0.25, help="fraction of each training file's demos held out")
    p.add_argument("--show", action="store_true", help="print each held-out plan and its rollout")
    a = p.parse_args(argv)
    train: list[StepExample] = []
    test: list[StepExample] = []
    for path in a.train:
        exs = step_examples([path])
        demos = sorted({e.demo for e in exs}, key=lambda d: int(d.rsplit("_", 1)[-1]))
        held = set(demos[len(demos) - round(a.holdout * len(demos)) :])
        train += [e for e in exs if e.demo not in held]
        test += [e for e in exs if e.demo in held]
    test += step_examples(a.test)
    text = TextConfig(dim=a.dim, layers=a.layers, max_tokens=64)
    cfg = StepPlannerConfig.from_examples(
        train,
        text=text,
        layers=a.layers,
        compose_prob=a.compose_prob,
        substitute_prob=a.substitute_prob,
        coordinate_prob=a.coordinate_prob,
        bind_prob=a.bind_prob,
    )
    model, info = fit_step_planner(train, test, a.steps, a.seed, batch_size=a.batch_size, config=cfg)
    if a.show:
        for e, plan in demo_plans(test):
            got = model.rollout(e.instruction, len(plan) + 3)
            print("ok " if got == [normalize(s) for s in plan] else "BAD", e.level, e.task, repr(e.instruction), got)
    info["val"]["L1-train"] = evaluate_step_planner(model, train)["all"]
    info["val"]["by_task"] = {
        task: evaluate_step_planner(model, [e for e in test if e.task == task])["all"]
        for task in sorted({e.task for e in test})
    }
    print(json.dumps({"templates": cfg.templates, "train_examples": len(train), **info}, indent=1))


if __name__ == "__main__":
    main()
