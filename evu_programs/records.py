"""Typed records of what a run did; written to disk as JSON with a schema version."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from evu_programs.envs.base import Task

__all__ = ["SCHEMA_VERSION", "LMCall", "StepRecord", "EpisodeRecord", "RunManifest"]

SCHEMA_VERSION = 1


class LMCall(BaseModel):
    """One LM call made while deciding a step."""

    step: str = Field(description="Which composition step (predictor) made the call.")
    messages: list[dict[str, Any]] = Field(default_factory=list, description="Exactly what was sent.")
    completion: str = Field(default="", description="The raw completion text.")
    prompt_tokens: int = 0
    completion_tokens: int = 0
    reasoning_tokens: int = Field(default=0, description="Hidden reasoning tokens a provider reported.")
    cached: bool = Field(
        default=False, description="Served from DSPy's cache; tokens are the original call's."
    )
    latency_s: float = 0.0
    constraint: str = Field(default="none", description="Decoding constraint: none, format or actions.")


class StepRecord(BaseModel):
    """One env step: the parsed fields, the action, and what the env answered."""

    t: int
    fields: dict[str, str] = Field(default_factory=dict, description="Parsed fields other than the action.")
    action: str = Field(default="", description="As parsed from the completion, before any matching.")
    valid: bool = False
    observation: str = ""
    reward: float = 0.0
    score: float = 0.0
    done: bool = False
    parse_error: str | None = None
    calls: list[LMCall] = Field(default_factory=list)

    @property
    def prompt_tokens(self) -> int:
        return sum(c.prompt_tokens for c in self.calls)

    @property
    def completion_tokens(self) -> int:
        return sum(c.completion_tokens for c in self.calls)


class EpisodeRecord(BaseModel):
    """One finished (or errored) episode, a line of `episodes.jsonl`."""

    schema_version: int = SCHEMA_VERSION
    episode_id: str
    task: Task
    variant: str
    mode: str
    model: str = ""
    goal: str = ""
    success: bool = False
    score: float = 0.0
    steps: int = 0
    legacy_done: bool = Field(
        default=False,
        description="LEGACY outcome counted by the reference code: the episode ended `done` before the "
        "step limit, whatever the score. Reported for comparison with published numbers only.",
    )
    invalid_actions: int = 0
    prompt_tokens: int = Field(default=0, description="All calls, cached ones at their original count.")
    completion_tokens: int = 0
    cached_calls: int = 0
    reasoning_tokens: int = 0
    cached_prompt_tokens: int = Field(default=0, description="The part of prompt_tokens from cached calls.")
    cached_completion_tokens: int = 0
    lm_calls: int = 0
    lm_latency_s: float = 0.0
    wall_time_s: float = 0.0
    error: str | None = None
    trajectory: list[StepRecord] = Field(default_factory=list)

    @property
    def grounding_rate(self) -> float:
        """Valid actions / actions (1.0 for an episode with no step)."""
        return (self.steps - self.invalid_actions) / self.steps if self.steps else 1.0


class RunManifest(BaseModel):
    """The configuration of a run (`manifest.json`); never holds a secret."""

    schema_version: int = SCHEMA_VERSION
    created: str
    env: str
    variant: str
    mode: str
    split: str
    split_file: str | None = None
    limit: int | None = None
    max_steps: int | None = None
    history: int | None = None
    model: str
    lm_kwargs: dict[str, Any] = Field(default_factory=dict)
    adapter: str = "text"
    constrain: str = "none"
    cache_dir: str | None = None
    generated_data: bool = Field(
        default=False, description="Tasks are offline generated games, not benchmark."
    )
    env_options: dict[str, Any] = Field(default_factory=dict, description="Options the env was made with.")
    env_facts: dict[str, Any] = Field(
        default_factory=dict, description="The env's own account of its options (`EnvSpec.manifest_facts`)."
    )
    versions: dict[str, str] = Field(default_factory=dict)
    git_revision: str | None = None
    n_tasks: int = 0
