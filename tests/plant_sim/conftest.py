import pytest

from plant_sim.params import load_vehicle


@pytest.fixture(scope="session")
def table1():
    return load_vehicle("paper_table1")


@pytest.fixture(scope="session")
def loaded():
    return load_vehicle("loaded_offset_cog")
