import pytest

from lerobot_casil.priors import PriorFileError, load_task_priors, option_vocabulary, read_prior_file, slugify

TASK = "Pick up the block and place it at the target."


def write(path, text, encoding="utf-8"):
    path.write_bytes(text.encode(encoding))
    return path


def test_parse_ignores_comments_and_blank_lines(tmp_path):
    f = write(tmp_path / "p.txt", "# a comment\n\n  Find   rubbish. \n# another\nPick up rubbish.\n")
    prior = read_prior_file(f)
    assert prior.skills == ["Find rubbish.", "Pick up rubbish."]
    assert prior.task is None


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "has no skills"),
        ("# only\n# comments\n\n", "has no skills"),
        ("Grasp.\nMove.\nGrasp.\n", "listed twice"),
        ("# task: a\n# task: b\nGrasp.\n", "second '# task:'"),
    ],
)
def test_malformed_files_raise(tmp_path, text, message):
    with pytest.raises(PriorFileError, match=message):
        read_prior_file(write(tmp_path / "p.txt", text))


def test_non_utf8_file_raises(tmp_path):
    f = tmp_path / "p.txt"
    f.write_bytes(b"Grasp the \xff\xfe mug.\n")
    with pytest.raises(PriorFileError, match="not valid UTF-8"):
        read_prior_file(f)


def test_missing_file_raises(tmp_path):
    with pytest.raises(PriorFileError, match="not found"):
        load_task_priors(tmp_path / "nope.txt", [TASK])


def test_folder_matches_by_slug_and_by_header(tmp_path):
    write(tmp_path / f"{slugify(TASK)}.txt", "A.\nB.\n")
    write(tmp_path / "whatever.txt", "# task: Open the drawer\nGrasp handle.\nB.\n")
    priors = load_task_priors(tmp_path, [TASK, "Open the drawer"])
    assert priors == {TASK: ["A.", "B."], "Open the drawer": ["Grasp handle.", "B."]}
    # The shared skill text "B." is one option.
    assert option_vocabulary(priors) == ["A.", "B.", "Grasp handle."]


def test_task_without_file_names_the_expected_file(tmp_path):
    write(tmp_path / "other.txt", "A.\n")
    with pytest.raises(PriorFileError, match=slugify(TASK) + ".txt"):
        load_task_priors(tmp_path, [TASK])


def test_unused_prior_file_warns(tmp_path, caplog):
    write(tmp_path / f"{slugify(TASK)}.txt", "A.\n")
    write(tmp_path / "stray.txt", "# task: Something else\nB.\n")
    load_task_priors(tmp_path, [TASK])
    assert "matches no task" in caplog.text


def test_single_file_applies_to_every_task(tmp_path):
    f = write(tmp_path / "p.txt", "A.\nB.\n")
    assert load_task_priors(f, ["t1", "t2"]) == {"t1": ["A.", "B."], "t2": ["A.", "B."]}


def test_canonical_fetch_priors_match_the_env(tmp_path):
    from pathlib import Path

    from lerobot_casil.bench.envs.fetch import FETCH_PRIORS, FETCH_TASK

    canonical = Path(__file__).parents[2] / "configs" / "priors"
    assert load_task_priors(canonical, [FETCH_TASK]) == {FETCH_TASK: FETCH_PRIORS}


@pytest.mark.parametrize(
    "encoding, prefix",
    [("utf-8", "\ufeff"), ("utf-16", ""), ("utf-16-le", "\ufeff"), ("utf-16-be", "\ufeff")],
    ids=["utf8_bom", "utf16", "utf16_le_bom", "utf16_be_bom"],
)
def test_editor_encodings_with_a_byte_order_mark_keep_their_task_header(tmp_path, encoding, prefix):
    """A BOM (Windows editors write one) must not hide the '# task:' header; UTF-16 with a BOM is read too."""
    folder = tmp_path / "priors"
    folder.mkdir()
    write(folder / "any_name.txt", f"{prefix}# task: {TASK}\r\nReach.\r\nGrasp.\r\n", encoding)
    assert load_task_priors(folder, [TASK]) == {TASK: ["Reach.", "Grasp."]}


def test_list_markers_are_stripped_with_one_warning(tmp_path, caplog):
    f = write(tmp_path / "p.txt", "1. Reach the block.\n2) Grasp it.\n- Carry it.\n* Hold it.\n\u2022 Let go.\n"
                                  "1.5 cm up is enough.\n")
    with caplog.at_level("WARNING"):
        prior = read_prior_file(f)
    assert prior.skills == ["Reach the block.", "Grasp it.", "Carry it.", "Hold it.", "Let go.", "1.5 cm up is enough."]
    warnings = [r for r in caplog.records if "list markers" in r.getMessage()]
    assert len(warnings) == 1 and "5 line(s)" in warnings[0].getMessage() and str(f) in warnings[0].getMessage()


def test_unicode_spaces_and_zero_width_characters_do_not_make_new_skills(tmp_path):
    f = write(tmp_path / "p.txt", "\u200bReach\u00a0the\u3000block.\u2060\nReach the block.\u200b\n")
    with pytest.raises(PriorFileError, match="listed twice"):  # the same skill, once its invisible parts go
        read_prior_file(f)


def test_a_task_header_matches_a_dataset_task_that_differs_only_in_whitespace(tmp_path):
    folder = tmp_path / "priors"
    folder.mkdir()
    write(folder / "x.txt", f"# task: {TASK}\nReach.\n")
    task = TASK + " \n"
    assert load_task_priors(folder, [task]) == {task: ["Reach."]}


def test_a_text_longer_than_the_encoder_reads_is_warned_about(caplog):
    from lerobot_casil.text import MAX_TEXT_TOKENS, MINILM_ID, embed_texts

    long = " ".join(["grasp the red block"] * 40)
    with caplog.at_level("WARNING"):
        embed_texts(["Reach.", long], MINILM_ID)
    messages = [r.getMessage() for r in caplog.records if "tokens" in r.getMessage()]
    assert len(messages) == 1 and f"first {MAX_TEXT_TOKENS}" in messages[0] and "grasp the red block" in messages[0]
