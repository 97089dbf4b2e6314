"""A read-only picture of an environment's ground truth, in one shape for every env.

Envs that can show their state implement `world_state()` (see `EnvSpec.world_state`); the
belief probes (`evu_programs.probing`) turn it into yes/no questions with known answers.
The shape is deliberately small: where the agent is, what it holds, and for each object in
scope where it sits and which of its switchable states hold."""

from __future__ import annotations

from pydantic import BaseModel, Field

__all__ = ["ObjectState", "WorldState"]


class ObjectState(BaseModel):
    """One object as the engine sees it (names as the agent reads them in observations)."""

    name: str
    room: str | None = Field(default=None, description="The room it is in; None in one-room envs.")
    parent: str | None = Field(default=None, description="The container or surface holding it, if any.")
    relation: str = Field(default="in", description="How it sits on `parent`: 'in' or 'on'.")
    held: bool = Field(default=False, description="The agent carries it (in its inventory or a hand).")
    portable: bool = Field(default=True, description="The agent could pick it up (False for furniture).")
    open: bool | None = Field(default=None, description="Open (True) or closed (False); None: not openable.")
    on: bool | None = Field(default=None, description="Switched on (True) or off; None: not switchable.")
    properties: dict[str, bool] = Field(
        default_factory=dict, description="Env-specific boolean states, e.g. {'clean': True}."
    )


class WorldState(BaseModel):
    """The agent's location, the places it could be, and the objects in scope."""

    env: str
    location: str | None = Field(description="The room (or, in ALFWorld, the receptacle) the agent is at.")
    location_word: str = Field(default="in", description="'in the kitchen' or 'at the countertop 1'.")
    places: list[str] = Field(default_factory=list, description="Every place the agent could be.")
    objects: list[ObjectState] = Field(default_factory=list)

    @property
    def inventory(self) -> list[str]:
        """Names of the objects the agent holds."""
        return [o.name for o in self.objects if o.held]
