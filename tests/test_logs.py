"""formation_np.training.logs: the training logs a resumed run cuts back and appends to."""
import pytest

from formation_np.training.logs import EPISODE_COLUMNS, CsvLog, read_log


def test_a_resumed_log_keeps_the_rows_up_to_the_checkpoint_and_appends(tmp_path):
    path = tmp_path / "episodes.csv"
    log = CsvLog(path, EPISODE_COLUMNS)
    for k, t in enumerate((8, 16, 24)):
        log.write([k, t, -1.0, 0])
    log.close()
    log = CsvLog(path, EPISODE_COLUMNS, resume_at=16)
    log.write([9, 32, -2.0, 1])
    log.close()
    assert [r["transitions"] for r in read_log(path)] == ["8", "16", "32"]


@pytest.mark.parametrize("content", [b"\xff\xfe\x00binary", b'episode,"unterminated\n' + b"x" * 10])
def test_a_log_that_is_not_text_is_refused_naming_it(tmp_path, content):
    """A damaged log on resume: one ValueError naming the file (it was Python's 'utf-8' codec
    message, naming nothing)."""
    path = tmp_path / "episodes.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match="episodes.csv"):
        CsvLog(path, EPISODE_COLUMNS, resume_at=16)
