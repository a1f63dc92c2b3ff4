"""The incremental learner's round record (what it decided and why)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from piflog.recording import channels as ch
from piflog.recording.channels import Channel, JsonObject
from piflog.recording.messages.codec import (
    _int,
    _number,
    _objects,
    _opt_number,
    _opt_object,
    _Record,
    _require,
    _str,
    _wrong,
)


@dataclass(frozen=True, kw_only=True)
class LearnRoundRecord(_Record):
    """``/piflog/learn/round``: one round's decision of the incremental learner
    (``piflog.LearnRound``). Typed at the top level; the cells, chosen trials, race rival,
    control variate and verification are the learner's own entries (``piflog.learn`` builds
    and reads them; ``schemas/LearnRound.json`` describes each)."""

    CHANNEL: ClassVar[Channel] = ch.LEARN_ROUND

    round: int
    trials: int
    budget: int
    leader: JsonObject | None
    rivals: tuple[JsonObject, ...]
    separation: JsonObject | None
    chosen: tuple[JsonObject, ...]
    race_rival: JsonObject | None = None
    control_variate: JsonObject | None = None
    phase: Literal["explore", "verify"] | None = None
    verification: JsonObject | None = None
    stop: str | None
    acquisition: str
    bound: str
    confidence: float
    epsilon: float
    target: float | None
    seed: int

    def to_json(self) -> JsonObject:
        out: JsonObject = {
            "round": self.round,
            "trials": self.trials,
            "budget": self.budget,
            "leader": self.leader,
            "rivals": list(self.rivals),
            "separation": self.separation,
            "chosen": list(self.chosen),
            "race_rival": self.race_rival,
            "control_variate": self.control_variate,
        }
        if self.phase is not None:
            out["phase"] = self.phase
        out["verification"] = self.verification
        out["stop"] = self.stop
        out["acquisition"] = self.acquisition
        out["bound"] = self.bound
        out["confidence"] = self.confidence
        out["epsilon"] = self.epsilon
        out["target"] = self.target
        out["seed"] = self.seed
        return out

    @classmethod
    def from_json(cls, data: JsonObject) -> LearnRoundRecord:
        what = cls.CHANNEL.topic
        required = ("round", "trials", "budget", "leader", "rivals", "separation", "chosen")
        _require(data, required, what)
        _require(data, ("stop", "acquisition", "bound", "confidence", "epsilon"), what)
        _require(data, ("target", "seed"), what)
        phase = data.get("phase")
        if phase not in (None, "explore", "verify"):
            raise _wrong("phase", phase, "explore or verify", what)
        stop = data["stop"]
        if stop is not None and type(stop) is not str:
            raise _wrong("stop", stop, "a string or null", what)
        return cls(
            round=_int(data, "round", what),
            trials=_int(data, "trials", what),
            budget=_int(data, "budget", what),
            leader=_opt_object(data, "leader", what),
            rivals=_objects(data["rivals"], "rivals", what),
            separation=_opt_object(data, "separation", what),
            chosen=_objects(data["chosen"], "chosen", what),
            race_rival=_opt_object(data, "race_rival", what),
            control_variate=_opt_object(data, "control_variate", what),
            phase=phase,
            verification=_opt_object(data, "verification", what),
            stop=stop,
            acquisition=_str(data, "acquisition", what),
            bound=_str(data, "bound", what),
            confidence=_number(data, "confidence", what),
            epsilon=_number(data, "epsilon", what),
            target=_opt_number(data, "target", what),
            seed=_int(data, "seed", what),
        )


#: Every JSON channel's record.
