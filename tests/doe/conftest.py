import pytest

from doe_helpers import EXAMPLES


@pytest.fixture(scope="session")
def bbd_table():
    from demcal.doe import read_table

    return read_table(EXAMPLES / "paper-box-behnken.csv")


@pytest.fixture(scope="session")
def paper_surface(bbd_table):
    from demcal.doe import fit_response_surface, table_design

    td = table_design(bbd_table, ["X2", "X3", "X5"])
    return fit_response_surface(td.coded, bbd_table.column("angle"), td.labels, model="quadratic",
                                factors=td.factors)
