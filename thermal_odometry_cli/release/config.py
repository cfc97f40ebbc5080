"""``release.toml``: what only the curator can say about a dataset release."""

from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from thermal_odometry_cli.errors import ThermalOdometryError, UsageError

RELEASE_FILE = "release.toml"
UNANSWERED = "*Not answered by the curator (release.toml).*"


class ReleaseError(ThermalOdometryError):
    """A release that cannot be built or does not verify."""


class ReleaseVersionError(ReleaseError, UsageError):
    """``--version`` is not X.Y.Z (the CLI exits 2, like click's own usage errors)."""


class NoSuchReleaseError(ReleaseError, UsageError):
    """The path given to ``todo release verify`` is neither an archive nor a directory."""


class DamagedArchiveError(ReleaseError):
    """A release archive is truncated or corrupt: it cannot be read to its end."""


TEMPLATE = """# release.toml: what only you, the curator, can say about this dataset.
# `todo release` fills every fact the data can answer (counts, durations,
# sensor settings, speeds, drops, simulated or recorded) by itself. Leave a
# field empty ("") when you have no answer: the datasheet will say the
# question is unanswered rather than invent one.

# A short name: the release directory and archive are NAME-VERSION.
name = "thermal-odometry"
# The release's version (X.Y.Z); `todo release --version` overrides it.
version = "0.1.0"
# The title shown on the dataset card.
title = "Rotational odometry with an ultra-low-resolution thermal camera"
# Who made it: one entry per person, "Family, Given" or an organisation.
authors = []
# Who to write to about it (an e-mail address or a URL).
contact = ""
# The licence, as an SPDX identifier (CC-BY-4.0 is the usual one for data).
license = "CC-BY-4.0"
# Where it will be published (a URL), if known.
url = ""
# What is it, in a paragraph?
description = ""
# Motivation: for what purpose was the dataset created? Who funded it?
purpose = ""
funding = ""
# Collection: who collected the data, and were they paid?
collectors = ""
# Ethics: was there an ethical review? Were people recorded, and did they consent?
ethical_review = ""
consent = ""
# Uses: what is it for, and what should it not be used for?
intended_uses = ""
out_of_scope_uses = ""
# Known biases, risks and limitations beyond those the data shows.
limitations = ""
# Maintenance: who hosts it, how will errata and new versions be handled?
maintenance = ""
# Anything else a user should know?
other = ""
"""


# The fields a release takes from the defaults when the file does not set them, and what
# to write instead: the release is still built, but the curator should know it carries a
# version and a licence nobody chose (the template sets both; a hand-written file may not).
DEFAULTED_HINTS: dict[str, str] = {
    "version": 'write version = "X.Y.Z" or give --version X.Y.Z',
    "license": 'write license = "..." with the SPDX identifier of the licence you choose '
    '(license = "CC-BY-4.0" keeps this one)',
}

# Fields of ReleaseConfig that are not keys of the file.
_NOT_KEYS = frozenset({"extra", "given"})


# What to write for each field left empty, for the warning `todo release` gives about it,
# in the template's order (name and version are not here: an empty one is an error).
HINTS: dict[str, str] = {
    "title": 'title = "...", the title shown on the dataset card',
    "authors": 'authors = ["Family, Given"], one entry per person or organisation; until then '
    'CITATION.cff and croissant.json name the author "Unknown"',
    "contact": 'contact = "..." with an e-mail address or a URL to write to about the dataset',
    "license": 'license = "CC-BY-4.0" (an SPDX identifier)',
    "url": 'url = "https://..." where it will be published; until then croissant.json says '
    "https://example.invalid/not-yet-published",
    "description": 'description = "..." saying what the dataset is, in a paragraph',
    "purpose": 'purpose = "...": for what purpose was the dataset created?',
    "funding": 'funding = "...": who funded it (or "none")?',
    "collectors": 'collectors = "...": who collected the data, and were they paid?',
    "ethical_review": 'ethical_review = "...": was there an ethical review?',
    "consent": 'consent = "...": were people recorded, and did they consent?',
    "intended_uses": 'intended_uses = "...": what is the dataset for?',
    "out_of_scope_uses": 'out_of_scope_uses = "...": what should it not be used for?',
    "limitations": 'limitations = "...": known biases, risks and limitations beyond those the '
    "data shows",
    "maintenance": 'maintenance = "...": who hosts it, and how will errata and new versions be '
    "handled?",
    "other": 'other = "...": anything else a user should know (or "none")',
}


@dataclass(frozen=True)
class ReleaseConfig:
    """The curator's answers (empty string: not answered)."""

    name: str = "thermal-odometry"
    version: str = "0.1.0"
    title: str = "Rotational odometry with an ultra-low-resolution thermal camera"
    authors: tuple[str, ...] = ()
    contact: str = ""
    license: str = "CC-BY-4.0"
    url: str = ""
    description: str = ""
    purpose: str = ""
    funding: str = ""
    collectors: str = ""
    ethical_review: str = ""
    consent: str = ""
    intended_uses: str = ""
    out_of_scope_uses: str = ""
    limitations: str = ""
    maintenance: str = ""
    other: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    given: frozenset[str] = frozenset()  # the keys the file sets (see defaulted())

    def answer(self, name: str) -> str:
        """The curator's answer, or the unanswered marker."""
        value = getattr(self, name)
        return str(value).strip() or UNANSWERED

    def unanswered(self, *, simulated: bool = False) -> list[str]:
        """The fields left empty, in the template's order.

        Args:
            simulated: the data is simulated, so nobody was recorded and ``consent``
                is not asked (the release says so itself).
        """

        def empty(value: str | tuple[str, ...]) -> bool:
            return not (value.strip() if isinstance(value, str) else any(a.strip() for a in value))

        return [n for n in HINTS if empty(getattr(self, n)) and not (simulated and n == "consent")]

    def defaulted(self, *, version_given: bool = False) -> list[str]:
        """``version`` and ``license`` when the file does not set them and they keep the
        defaults, which nobody chose for this dataset.

        Args:
            version_given: ``--version`` names the version, so it is chosen.
        """
        defaults = {f.name: f.default for f in fields(self)}
        return [
            n
            for n in DEFAULTED_HINTS
            if n not in self.given
            and getattr(self, n) == defaults[n]
            and not (n == "version" and version_given)
        ]

    def default_warnings(self, path: Path, *, version_given: bool = False) -> list[str]:
        """One line per field of :meth:`defaulted`, naming the default the release uses
        and what to write instead (the CLI prints them; the library never does)."""
        return [
            f"{path}: {n} is not set, so the release uses the default {n} = "
            f'"{getattr(self, n)}"; {DEFAULTED_HINTS[n]}'
            for n in self.defaulted(version_given=version_given)
        ]

    def warnings(self, path: Path, *, simulated: bool = False) -> list[str]:
        """One line per unanswered field and per unknown key of the file at ``path``,
        each saying what to write (the CLI prints them; the library never does)."""
        out = [
            f"{path}: {n} is not answered; write {HINTS[n]}"
            for n in self.unanswered(simulated=simulated)
        ]
        known = [f.name for f in fields(self) if f.name not in _NOT_KEYS]
        for key in self.extra:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"the fields are {', '.join(known)}"
            out.append(f"{path}: unknown field {key!r} is ignored; {hint}")
        return out

    @classmethod
    def read(cls, path: Path) -> ReleaseConfig:
        """Read a release.toml.

        Raises:
            ReleaseError: missing, not TOML, a value of the wrong type, or an empty name.
        """
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ReleaseError(
                f"no {path}: write one with `todo release init` and answer its questions"
            ) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ReleaseError(f"{path} is not valid TOML: {e}") from None
        known = {f.name for f in fields(cls)} - _NOT_KEYS
        kw: dict[str, Any] = {k: v for k, v in data.items() if k in known}
        for k, v in kw.items():
            if k == "authors":
                if not (isinstance(v, list) and all(isinstance(a, str) for a in v)):
                    raise ReleaseError(f"{path}: authors must be a list of names")
                kw[k] = tuple(v)
            elif not isinstance(v, str):
                raise ReleaseError(f"{path}: {k} must be a string")
        if not str(kw.get("name", cls.name)).strip():
            raise ReleaseError(f"{path}: name must not be empty (the release is NAME-X.Y.Z)")
        extra = {k: v for k, v in data.items() if k not in known}
        return cls(**kw, extra=extra, given=frozenset(kw))


def write_template(path: Path) -> Path:
    """Write the commented template; refuses to overwrite."""
    path = Path(path)
    if path.exists():
        raise ReleaseError(f"{path} exists already, not overwriting")
    path.write_text(TEMPLATE, encoding="utf-8")
    return path
