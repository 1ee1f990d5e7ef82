"""Cognition priors: the human-written, ordered skill descriptions of each task.

File format (UTF-8 text):

    # task: Pick up the block and place it at the red target.
    # Lines starting with '#' are comments, blank lines are ignored.
    Move the gripper above the block.
    Lower the gripper and grasp the block.
    Carry the block to the target.
    Hold the block at the target.

Each non-comment line is one skill, in the order a person would do them. Files as editors write them are
read as meant: a UTF-8 byte-order mark, UTF-16 with a byte-order mark, CRLF line ends, Unicode spaces and
zero-width characters are handled, and list markers at the start of a line (``1.``, ``1)``, ``-``, ``*``,
``•``) are stripped, with one warning per file, so that they do not become part of the skill text.

Matching a prior file to a dataset task string (the LeRobotDataset ``task``, CasIL's goal G):

1. ``priors_path`` is a single file: it applies to every task of the dataset, unless it carries a
   ``# task: <task string>`` header, in which case it applies to that task only.
2. ``priors_path`` is a folder: every ``*.txt`` file in it is read. A file with a ``# task: ...`` header
   belongs to exactly that task string; a file without one belongs to the task whose *slug* equals the
   file name's stem. The slug of a string is its lower-case form with every run of characters other
   than a-z and 0-9 replaced by ``_`` (``"Pick up the block."`` -> ``pick_up_the_block``).

Skills with the same text (after whitespace normalisation) in different tasks share one option.
"""

from __future__ import annotations

import codecs
import logging
import re
from dataclasses import dataclass
from pathlib import Path

logger = logging.getLogger(__name__)

TASK_HEADER = re.compile(r"^#\s*task\s*:\s*(.+?)\s*$", re.IGNORECASE)
LIST_MARKER = re.compile(r"^(?:\d{1,3}[.)]|[-*\u2022])\s+")  # "1. ", "2) ", "- ", "* ", "• " (not "1.5 cm")
INVISIBLE = dict.fromkeys(map(ord, "\ufeff\u200b\u200c\u200d\u2060"))  # BOM / zero-width characters

# Default folder name, inside a dataset's root, where `casil-collect` writes prior files and where the
# policy looks for them when `priors_path` is not given.
DATASET_PRIORS_DIRNAME = "cognition_priors"


class PriorFileError(ValueError):
    """A cognition-prior file is missing, unreadable or malformed. The message says which file and how to fix it."""


def slugify(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def skill_index(skills: list[str], skill: int | str, task: str) -> int:
    """0-based position of `skill` (its text, matched exactly or by slug, or an index, also as a digit string)
    in the prior list `skills` of `task`. ValueError naming the task and listing its skills otherwise."""
    if isinstance(skill, str) and skill.strip().isdigit():
        skill = int(skill)
    if isinstance(skill, int):
        if not 0 <= skill < len(skills):
            raise ValueError(f"Skill index {skill} is out of range: task {task!r} has {len(skills)} skills "
                             f"(0-{len(skills) - 1}): {skills}")
        return skill
    for same in (lambda a: a == skill, lambda a: slugify(a) == slugify(skill)):
        for k, text in enumerate(skills):
            if same(text):
                return k
    raise ValueError(f"Unknown skill {skill!r} for task {task!r}. Known skills (text or 0-{len(skills) - 1}): {skills}")


def normalize_skill(text: str) -> str:
    """Collapse whitespace so that trivially different spellings of one skill share an option."""
    return " ".join(text.split())


@dataclass(frozen=True)
class PriorFile:
    path: Path
    skills: list[str]
    task: str | None  # from a '# task:' header, if any


def read_prior_file(path: str | Path) -> PriorFile:
    """Parse one prior file. Raises PriorFileError for missing, non-UTF-8, empty or duplicated content."""
    path = Path(path)
    if not path.is_file():
        raise PriorFileError(f"Cognition-prior file not found: {path}. Create it with one skill description per line.")
    data = path.read_bytes()
    # Editors on Windows often write a byte-order mark; with UTF-16 it is how the encoding is known at all.
    encoding = "utf-16" if data[:2] in (codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE) else "utf-8-sig"
    try:
        text = data.decode(encoding)
    except UnicodeDecodeError as e:
        raise PriorFileError(f"Cognition-prior file {path} is not valid UTF-8 ({e}). Re-save it as UTF-8.") from e

    task = None
    skills: list[str] = []
    marked = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.translate(INVISIBLE).strip()
        if not line:
            continue
        if not line.startswith("#") and LIST_MARKER.match(line):
            line, marked = LIST_MARKER.sub("", line, count=1).strip(), marked + 1
            if not line:
                continue
        if line.startswith("#"):
            m = TASK_HEADER.match(line)
            if m:
                if task is not None:
                    raise PriorFileError(f"{path}:{lineno}: a second '# task:' header; a prior file belongs to one task.")
                task = m.group(1)
            continue
        skill = normalize_skill(line)
        if skill in skills:
            raise PriorFileError(
                f"{path}:{lineno}: skill {skill!r} is listed twice. Each skill of a task must be described once; "
                "merge the two lines or reword one of them."
            )
        skills.append(skill)
    if not skills:
        raise PriorFileError(
            f"Cognition-prior file {path} has no skills (only blank or '#' lines). "
            "Write one skill description per line, in the order they are performed."
        )
    if marked:
        logger.warning(f"{path}: stripped the list markers ('1.', '-', ...) of {marked} line(s); the line order is "
                       "the skill order, so no numbers are needed.")
    return PriorFile(path=path, skills=skills, task=task)


def load_task_priors(priors_path: str | Path, tasks: list[str]) -> dict[str, list[str]]:
    """Return {task string: [skill, ...]} for every task in `tasks`, read from a prior file or folder.

    Raises PriorFileError when a task has no prior file (naming the file that was looked for), when two files
    claim the same task, or when a file is malformed. Prior files for tasks absent from `tasks` only warn.
    """
    priors_path = Path(priors_path)
    if not tasks:
        raise PriorFileError("The dataset has no tasks; cannot match cognition priors.")
    if priors_path.is_file():
        prior = read_prior_file(priors_path)
        if prior.task is None:
            return {task: list(prior.skills) for task in tasks}
        files = [prior]
    elif priors_path.is_dir():
        files = [read_prior_file(p) for p in sorted(priors_path.glob("*.txt"))]
        if not files:
            raise PriorFileError(
                f"No '*.txt' cognition-prior files in folder {priors_path}; for dataset task {tasks[0]!r} "
                f"expected {priors_path / (slugify(tasks[0]) + '.txt')}."
            )
    else:
        raise PriorFileError(
            f"Cognition priors not found at {priors_path}: pass --policy.priors_path=<file or folder> (lerobot-train) "
            f"or --priors (casil-annotate), one '*.txt' file per task (format: lerobot_casil/priors.py). A dataset "
            f"written by lerobot-edit-dataset does not carry the original's cognition_priors/ folder: copy it over "
            f"or point to it."
        )

    by_task: dict[str, PriorFile] = {}
    by_slug: dict[str, PriorFile] = {}
    for f in files:
        # Headers match a task string up to whitespace (a dataset's task may end in a space or a newline).
        table, key = (by_task, normalize_skill(f.task)) if f.task is not None else (by_slug, f.path.stem)
        if key in table:
            raise PriorFileError(f"Two cognition-prior files for task {key!r}: {table[key].path} and {f.path}.")
        table[key] = f

    result: dict[str, list[str]] = {}
    used: set[Path] = set()
    for task in tasks:
        f = by_task.get(normalize_skill(task)) or by_slug.get(slugify(task))
        if f is None:
            where = priors_path if priors_path.is_dir() else priors_path.parent
            raise PriorFileError(
                f"No cognition-prior file for dataset task {task!r}. Expected {where / (slugify(task) + '.txt')} "
                f"or a file in {where} starting with the line '# task: {task}'."
            )
        result[task] = list(f.skills)
        used.add(f.path)
    for f in files:
        if f.path not in used:
            logger.warning(f"Cognition-prior file {f.path} matches no task of the dataset; it is ignored.")
    return result


def read_priors_without_dataset(priors_path: str | Path) -> dict[str, list[str]]:
    """{task: skills} of a prior file or folder read with no dataset to match against: each file must name its
    task with a `# task:` header (there is no dataset task string to match a file name to)."""
    priors_path = Path(priors_path)
    if priors_path.is_dir():
        paths = sorted(priors_path.glob("*.txt"))
        if not paths:
            raise PriorFileError(f"No '*.txt' cognition-prior files in folder {priors_path}.")
    elif priors_path.is_file():
        paths = [priors_path]
    else:
        raise PriorFileError(f"Cognition priors not found at {priors_path}.")
    result: dict[str, list[str]] = {}
    for path in paths:
        prior = read_prior_file(path)
        if prior.task is None:
            raise PriorFileError(
                f"{path} has no '# task: <task string>' header. Without a dataset the task a prior file belongs to "
                "is known only from its header: add one as the file's first line."
            )
        if prior.task in result:
            raise PriorFileError(f"Two cognition-prior files for task {prior.task!r} in {priors_path}.")
        result[prior.task] = list(prior.skills)
    return result


def write_prior_file(path: str | Path, task: str, skills: list[str]) -> None:
    """Write a prior file with a '# task:' header (used by the collection command)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = [f"# task: {task}", "# One skill per line, in the order a person would do them.", *skills, ""]
    path.write_text("\n".join(body), encoding="utf-8")


def option_vocabulary(task_priors: dict[str, list[str]]) -> list[str]:
    """Unique skill texts over all tasks, in first-seen order: option i of the model is vocabulary[i]."""
    vocab: list[str] = []
    for skills in task_priors.values():
        for s in skills:
            if s not in vocab:
                vocab.append(s)
    return vocab
