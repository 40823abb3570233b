"""Step planner: CLAP-style task decomposition with short-term memory.

From the task instruction and the memory of completed step instructions the planner predicts the
next step instruction, or that the task is done, as a step template plus a pointer into the
instruction (:mod:`clapmpc.coarse.step_templates`).

Model: one text encoder (:mod:`clapmpc.coarse.text`) encodes the instruction and the joined memory;
a fusion transformer runs over ``[CLS; instruction words; memory words]`` with segment embeddings
(instruction / earlier steps / last step) and exact-match features (does this word occur on the
other side, as in reading-comprehension readers). The CLS state classifies the template; the
template's embedding queries the instruction words for the span's start and end.

Examples are read by :mod:`clapmpc.coarse.step_examples`, augmented in training mode
(:meth:`StepPlanner.augment`) and trained through the one loop of :mod:`clapmpc.coarse.train`.
:mod:`clapmpc.coarse.step_understanding` says how well the planner understood an instruction.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from torch import nn
from torch.nn import functional as F

from clapmpc.coarse.config import ModelConfig, check_positive_int, check_probability
from clapmpc.coarse.contract import Progress, TrainDefaults, TrainingData
from clapmpc.coarse.plan_augment import Task, compose_tasks, coordinate
from clapmpc.coarse.rewrite import rewrite
from clapmpc.coarse.step_augment import decision, new_word, substitute
from clapmpc.coarse.step_examples import RETRACT_TEXT, StepExample
from clapmpc.coarse.step_templates import DONE, IGNORE, SLOT, induce_templates, label_step, render
from clapmpc.coarse.text import DEFAULT_TRAINED_KIND, TextConfig, build_text_encoder, normalize, tokenize
from clapmpc.coarse.understanding import NOUN_STOPS, Grounder, decode_frame, snap_to_phrase
from clapmpc.errors import ConfigError, DatasetError

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings

MEMORY_SEPARATOR = " ; "
Scored = tuple[str | None, str, float, tuple[str, ...]]  # step text (None: done), template, its probability, span


@dataclass(frozen=True)
class StepPlannerConfig(ModelConfig):
    """Configuration of the step planner; with the weights it is the whole checkpoint.

    Attributes:
        templates: step templates (DONE first), from :func:`~clapmpc.coarse.step_templates.induce_templates`.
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
            learns to copy by context rather than by word identity
            (:func:`~clapmpc.coarse.step_augment.substitute`).
        rewrite_prob: in training, chance that an instruction is rephrased by the rules of
            :mod:`clapmpc.coarse.rewrite` (synonyms, fillers, word order, references).
        frames: known action frames (training instructions and rewrites, with their plans' templates;
            :mod:`clapmpc.coarse.step_understanding`); entities: the plans' referred phrases.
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
    rewrite_prob: float = 0.3
    frames: tuple[str, ...] = ()
    entities: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "templates", tuple(self.templates))
        owner = type(self).__name__
        if not self.templates or self.templates[0] != DONE:
            raise ConfigError(f"{owner}.templates: expected {DONE!r} first, got {self.templates[:1]}")
        if len(set(self.templates)) != len(self.templates):
            raise ConfigError(f"{owner}.templates: duplicate templates")
        if not isinstance(self.text, TextConfig):
            raise ConfigError(f"{owner}.text: expected a TextConfig, got {type(self.text).__name__}")
        check_positive_int(owner, layers=self.layers, heads=self.heads, max_span=self.max_span)
        if self.text.dim % self.heads:
            raise ConfigError(f"{owner}.heads: {self.heads} does not divide text.dim={self.text.dim}")
        check_probability(owner, open_high=True, dropout=self.dropout)
        probs = ("compose_prob", "substitute_prob", "coordinate_prob", "bind_prob", "rewrite_prob")
        check_probability(owner, **{k: getattr(self, k) for k in probs})
        object.__setattr__(self, "frames", tuple(self.frames))
        object.__setattr__(self, "entities", tuple(self.entities))
        [decode_frame(text) for text in self.frames]  # raises on a malformed one

    @classmethod
    def from_examples(cls, examples: Iterable[StepExample], **kw: Any) -> StepPlannerConfig:
        """A config whose templates are induced from training examples."""
        text = kw.get("text", TextConfig(max_tokens=64))
        return cls(templates=induce_templates(list(examples), text.max_tokens), **kw)


class StepPlanner(nn.Module):
    """Next step instruction (template + pointer span) from instruction and memory."""

    name: ClassVar[str] = "planner"
    config_class: ClassVar[type] = StepPlannerConfig
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults(steps=1500, lr=2e-3, batch_size=64)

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
        self._grounder: Grounder | None = None

    @property
    def device(self) -> torch.device:
        """Device of the weights."""
        return self.cls.device

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """A planner with the templates of the training plans, on the step examples of ``files``.

        A ``settings.val_fraction`` share of the demonstrations (drawn with ``settings.seed``) is held out.

        Raises:
            DatasetError: the files hold no step examples to train on.
        """
        from clapmpc.coarse.step_examples import step_examples
        from clapmpc.coarse.step_understanding import planner_frames

        examples = step_examples(files)
        demos = sorted({e.demo for e in examples})
        gen = torch.Generator().manual_seed(settings.seed)
        held = {demos[i] for i in torch.randperm(len(demos), generator=gen)[: int(settings.val_fraction * len(demos))]}
        train = [i for i, e in enumerate(examples) if e.demo not in held]
        val = [i for i, e in enumerate(examples) if e.demo in held]
        if not train:
            raise DatasetError(f"{', '.join(map(str, files))}: no planner examples to train on")
        text = TextConfig(kind=settings.text_encoder or DEFAULT_TRAINED_KIND, max_tokens=64)
        model = cls(StepPlannerConfig.from_examples([examples[i] for i in train], text=text))
        frames, entities = planner_frames(model, [examples[i] for i in train])
        model = cls(replace(model.config, frames=frames, entities=entities))
        return examples_training_data(model, examples, train, val)

    # ------------------------------------------------------------ batches

    def augment(self, examples: Sequence[StepExample], rng: random.Random) -> list[StepExample]:
        """Training augmentations: composed tasks, rephrasings and word substitutions (see the config)."""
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
            elif rng.random() < cfg.rewrite_prob:  # one task rephrased (compositions keep their forms)
                e = replace(e, instruction=rewrite(e.instruction, rng))
            if rng.random() < cfg.substitute_prob:
                inst = set(tokenize(e.instruction))
                used = {w for t in (*e.memory, e.target or "") for w in tokenize(t)}
                shared = sorted((inst & used) - self._literals)
                if shared:
                    vocabulary = getattr(getattr(self.text, "backbone", None), "words", ())
                    e = substitute(e, rng.choice(shared), new_word(rng, vocabulary, self._literals | NOUN_STOPS))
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
    def predict_scored(self, instructions: Sequence[str], memories: Sequence[Sequence[str]]) -> list[Scored]:
        """Next step of each (instruction, memory): (text or None = done, template, its probability, span words)."""
        was_training = self.training
        self.eval()
        exs = [
            StepExample(i, tuple(s for s in m if normalize(s) != RETRACT_TEXT), None)
            for i, m in zip(instructions, memories, strict=True)
        ]
        batch = self.make_batch(exs)
        cls, words, mask = self._encode(batch)
        probs = F.softmax(self.template_head(cls), -1)
        prob, template = probs.max(-1)
        s_log, e_log = self._span_logits(cls, words, mask, template)
        # best span with start <= end < start + max_span
        t = s_log.shape[1]
        pair = F.log_softmax(s_log, -1)[:, :, None] + F.log_softmax(e_log, -1)
        i = torch.arange(t, device=pair.device)
        ok = (i[None, :] >= i[:, None]) & (i[None, :] < i[:, None] + self.config.max_span)
        pair = pair.masked_fill(~ok[None], torch.finfo(pair.dtype).min)
        best = pair.reshape(len(exs), -1).argmax(-1)
        out: list[Scored] = []
        for b, k in enumerate(template.tolist()):
            name = self.config.templates[k]
            if name == DONE:
                out.append((None, name, float(prob[b]), ()))
                continue
            words = batch["instruction_words"][b]
            s, e = snap_to_phrase(words, *divmod(int(best[b]), t), s_log[b], e_log[b], self.config.max_span)
            span = tuple(words[s : e + 1])
            out.append((render(name, span), name, float(prob[b]), span if SLOT in name.split() else ()))
        self.train(was_training)
        return out

    def predict_batch(self, instructions: Sequence[str], memories: Sequence[Sequence[str]]) -> list[str | None]:
        """Next step text (None = done) for each (instruction, memory) pair; retracts in memory are ignored."""
        return [p[0] for p in self.predict_scored(instructions, memories)]

    def predict(self, instruction: str, memory: Sequence[str]) -> str | None:
        """Next step text given the completed steps, or None when the task is done."""
        return self.predict_batch([instruction], [memory])[0]

    def rollout_scored(self, instruction: str, max_steps: int = 12) -> tuple[list[str], list[str], float, list]:
        """The whole plan with its templates, the lowest template probability and the spans pointed at."""
        plan: list[str] = []
        templates: list[str] = []
        spans: list[tuple[str, ...]] = []
        lowest = 1.0
        for _ in range(max_steps):
            step, template, prob, span = self.predict_scored([instruction], [plan])[0]
            lowest = min(lowest, prob)
            if step is None:
                break
            plan.append(step)
            templates.append(template)
            spans.append(span)
        return plan, templates, lowest, spans

    def rollout(self, instruction: str, max_steps: int = 12) -> list[str]:
        """The whole plan, feeding each predicted step back as memory (stops at done or ``max_steps``)."""
        return self.rollout_scored(instruction, max_steps)[0]


def examples_training_data(
    model: StepPlanner, examples: Sequence[StepExample], train: Iterable[int], val: Iterable[int] = ()
) -> TrainingData:
    """Training data of a planner on given examples (indices into ``examples``); its checkpoint needs no extra."""

    def batch(indices: Sequence[int]) -> dict[str, Any]:
        return model.make_batch([examples[i] for i in indices])

    return TrainingData(model, list(train), list(val), batch, {})
