"""Strict pydantic base model shared by every config section (unknown keys are errors)."""
from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """Config section: unknown keys rejected, values validated on assignment, immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)
