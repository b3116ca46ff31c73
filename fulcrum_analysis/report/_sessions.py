"""How the report names and shows the sessions of a cohort: by session (file), never by id.

Two sessions may carry the same patient id (a repeat biopsy, or a pseudonym typed twice): the
report keeps them apart. Each analysed session gets

* a **name** for its output files, ``NN-<id>`` (``01-SYN-S0-P01``): ``NN`` is the session's
  position in the report, so names are unique by construction, whatever the ids; the id part is
  only there to be read (:func:`safe_name`: ASCII letters, digits, ``_ . -``, never a name
  Windows reserves);
* a **label** to show: the id alone when the patient has one session in the cohort, else
  ``"a (session 1 of 2)"``, and a **heading** that also names the file
  (``"a (session 1 of 2, file x.mcap)"``).

Labels hold the id as it is; what shows them (terminal, HTML, figures) escapes it
(:func:`fulcrum_analysis._text.printable`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["SessionKey", "safe_name", "session_keys", "session_labels"]

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")

#: Device names Windows reserves: ``CON``, ``con.txt`` or ``Com1.json`` cannot be created there.
_RESERVED = re.compile(r"(CON|PRN|AUX|NUL|COM[0-9]|LPT[0-9])(\..*)?", re.IGNORECASE)


def safe_name(text: str, *, max_len: int = 60) -> str:
    """A file-name-safe version of ``text`` (an id read from a file): ``[A-Za-z0-9_.-]`` only.

    Runs of other characters (control and bidirectional-override characters among them) and of
    dots become ``_``; leading and trailing ``.``, ``_``, ``-`` are removed (no hidden files, no
    ``..``); a name Windows reserves (``CON``, ``aux``, ``NUL.txt``, ``COM1`` ...) gets a
    trailing ``_``; an empty result becomes ``"patient"``.
    """
    name = re.sub(r"\.{2,}", "_", _UNSAFE.sub("_", text))
    name = re.sub(r"_{2,}", "_", name).strip("._-")[:max_len].strip("._-")
    if _RESERVED.fullmatch(name):
        stem, dot, rest = name.partition(".")
        name = f"{stem}_{dot}{rest}"
    return name or "patient"


@dataclass(frozen=True)
class SessionKey:
    """Who one analysed session of a report is, and how its outputs are named.

    Attributes
    ----------
    name
        Output name, unique in the report: ``NN-<safe id>``.
    patient_id
        The session's patient id, as found.
    file_name
        The session's file (``""`` for a session that was never a file).
    ordinal, count
        This is session ``ordinal`` (1-based, in report order) of the ``count`` sessions of
        ``patient_id`` in the report.
    """

    name: str
    patient_id: str
    file_name: str
    ordinal: int
    count: int

    @property
    def label(self) -> str:
        """``"a"``, or ``"a (session 1 of 2)"`` for a patient with several sessions."""
        if self.count == 1:
            return self.patient_id
        return f"{self.patient_id} (session {self.ordinal} of {self.count})"

    @property
    def heading(self) -> str:
        """The label, naming the file too when the patient has several sessions."""
        if self.count == 1:
            return self.patient_id
        where = f", file {self.file_name}" if self.file_name else ""
        return f"{self.patient_id} (session {self.ordinal} of {self.count}{where})"


def session_keys(sessions: Sequence[tuple[str, str]]) -> list[SessionKey]:
    """The keys of a report's sessions, given ``(patient_id, file_name)`` in report order."""
    width = max(2, len(str(len(sessions))))
    total: dict[str, int] = {}
    for pid, _ in sessions:
        total[pid] = total.get(pid, 0) + 1
    seen: dict[str, int] = {}
    keys = []
    for k, (pid, file_name) in enumerate(sessions, start=1):
        seen[pid] = seen.get(pid, 0) + 1
        name = f"{k:0{width}d}-{safe_name(pid)}"
        keys.append(SessionKey(name, pid, file_name, seen[pid], total[pid]))
    return keys


def session_labels(patient_ids: Sequence[str]) -> list[str]:
    """:attr:`SessionKey.label` of each session, given the sessions' patient ids in order."""
    return [k.label for k in session_keys([(pid, "") for pid in patient_ids])]
