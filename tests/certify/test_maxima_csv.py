"""`read_maxima_csv`: one column of a CSV file, checked for what a GEV fit needs."""

from pathlib import Path

import numpy as np
import pytest

from assay.certify.maxima_csv import MINIMUM_VALUES, read_maxima_csv

DATA = Path(__file__).resolve().parents[1] / "data"


def write(tmp_path, text, name="maxima.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_reads_a_reference_data_set_as_the_csv_module_does():
    values = read_maxima_csv(DATA / "portpirie.csv", "SeaLevel")
    lines = (DATA / "portpirie.csv").read_text().split()[1:]
    expected = [float(line.split(",")[1]) for line in lines]
    assert values.dtype == np.float64 and values.tolist() == expected
    assert len(values) == 65 and values[0] == 4.03
    np.testing.assert_array_equal(
        read_maxima_csv(DATA / "portpirie.csv", "SeaLevel", negate=True), -values
    )


def test_the_only_column_is_taken_and_empty_cells_and_blank_lines_are_skipped(tmp_path):
    numbers = [f"{0.5 * i}" for i in range(12)]
    path = write(
        tmp_path, "\n\nmax\n" + "\n".join(numbers[:5]) + "\n\n \n" + "\n".join(numbers[5:])
    )
    np.testing.assert_array_equal(read_maxima_csv(path), 0.5 * np.arange(12))


@pytest.mark.parametrize(
    ("text", "column", "message"),
    [
        ("a,b\n1,2\n", None, "has columns ['a', 'b']: choose one with --column"),
        ("a,b\n1,2\n", "c", "has no column 'c'; its columns are ['a', 'b']"),
        ("a\n", None, "has no data rows under a header"),
        ("", None, "has no data rows under a header"),
        (
            "a\n" + "1\n" * 9,
            None,
            f"column 'a' of {{path}} has 9 values; at least {MINIMUM_VALUES}",
        ),
        ("a\n" + "2.5\n" * 12, None, "is constant; a GEV cannot be fitted"),
        # rows count from 1 under the header, the blank line (row 2) included
        ("a\n1\n\nx\n4\ny\n" + "1\n" * 10, None, "rows 3, 5 of column 'a' are not numbers"),
        ("a\n1\nnan\n" + "1\n" * 10 + "inf\n", None, "rows 2, 13 of column 'a' are NaN or"),
    ],
)
def test_what_a_fit_cannot_take_is_refused_naming_the_file(tmp_path, text, column, message):
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as error:
        read_maxima_csv(path, column)
    assert message.format(path=path) in str(error.value)
    assert str(path) in str(error.value)


def test_not_numbers_name_the_first_and_list_at_most_ten_rows(tmp_path):
    path = write(tmp_path, "a\n" + "x\n" * 12 + "1\n" * 10)
    with pytest.raises(ValueError) as error:
        read_maxima_csv(path)
    assert "rows 1, 2, 3, 4, 5, 6, 7, 8, 9, 10 and 2 more of column 'a' are not numbers" in str(
        error.value
    )
    assert "(first: 'x'; data rows counted from 1 under the header)" in str(error.value)


def test_a_missing_or_unreadable_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"missing.csv does not exist"):
        read_maxima_csv(tmp_path / "missing.csv")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00a\n")
    with pytest.raises(ValueError, match="is not a CSV file"):
        read_maxima_csv(binary)
    with pytest.raises(ValueError, match="cannot read"):
        read_maxima_csv(tmp_path)  # a folder
