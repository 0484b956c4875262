import csv

import pytest

from cornet.io import write_csv


def test_write_csv_writes_a_header_and_its_rows_and_leaves_no_temporary_file(tmp_path):
    path = write_csv(tmp_path / "sub" / "rows.csv", [{"obj_id": 7, "found": 1}, {"obj_id": 8, "found": 0}])
    with path.open(newline="") as stream:
        assert list(csv.DictReader(stream)) == [{"obj_id": "7", "found": "1"}, {"obj_id": "8", "found": "0"}]
    assert sorted(p.name for p in path.parent.iterdir()) == ["rows.csv"]
    with pytest.raises(ValueError, match="no rows"):
        write_csv(tmp_path / "empty.csv", [])
    assert not (tmp_path / "empty.csv").exists()
