"""The TUR stage's configuration: registration, multi-view mode and union filters."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from trainer.errors import ConfigError
from trainer.tur.multiview import MultiviewConfig
from trainer.tur.registration import RegistrationConfig
from trainer.tur.union import UnionConfig


def _build(cls: type[Any], data: dict[str, Any], where: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown {where} setting(s): {', '.join(unknown)}")
    return cls(**data)


@dataclass(frozen=True)
class TurConfig:
    """Everything that decides where registered points end up."""

    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    multiview: MultiviewConfig = field(default_factory=MultiviewConfig)
    union: UnionConfig = field(default_factory=UnionConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TurConfig:
        return cls(
            registration=_build(
                RegistrationConfig, dict(data.get("registration", {})), "registration"
            ),
            multiview=_build(MultiviewConfig, dict(data.get("multiview", {})), "multiview"),
            union=_build(UnionConfig, dict(data.get("union", {})), "union"),
        )

    def fingerprint(self) -> str:
        """sha256 of the canonical JSON of the config."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def with_mode(self, mode: str) -> TurConfig:
        return dataclasses.replace(self, multiview=dataclasses.replace(self.multiview, mode=mode))

    def with_voxel(self, voxel_size_m: float | None) -> TurConfig:
        return dataclasses.replace(
            self, union=dataclasses.replace(self.union, voxel_size_m=voxel_size_m)
        )
