import csv

import pytest

from cornet.io import InputError, read_csv, write_csv


def test_write_csv_writes_a_header_and_its_rows_and_leaves_no_temporary_file(tmp_path):
    path = write_csv(tmp_path / "sub" / "rows.csv", [{"obj_id": 7, "found": 1}, {"obj_id": 8, "found": 0}])
    with path.open(newline="") as stream:
        assert list(csv.DictReader(stream)) == [{"obj_id": "7", "found": "1"}, {"obj_id": "8", "found": "0"}]
    assert sorted(p.name for p in path.parent.iterdir()) == ["rows.csv"]
    with pytest.raises(ValueError, match="no rows"):
        write_csv(tmp_path / "empty.csv", [])
    assert not (tmp_path / "empty.csv").exists()


def test_read_csv_gives_the_rows_and_refuses_a_missing_file_or_missing_columns_naming_the_file(tmp_path):
    path = write_csv(tmp_path / "rows.csv", [{"obj_id": 7, "found": 1}, {"obj_id": 8, "found": 0}])
    assert read_csv(path, {"obj_id", "found"}, "rows") == [{"obj_id": "7", "found": "1"}, {"obj_id": "8", "found": "0"}]
    with pytest.raises(InputError, match=r"missing\.csv: no such file"):
        read_csv(tmp_path / "missing.csv", {"obj_id"}, "rows")
    with pytest.raises(InputError, match=r"rows\.csv: not rows of a bench \(needs the columns obj_id, seed\)"):
        read_csv(path, {"obj_id", "seed"}, "rows of a bench")
