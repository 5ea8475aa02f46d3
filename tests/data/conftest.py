import pytest
from data_helpers import write_synthetic_dataset


@pytest.fixture
def dataset_dir(tmp_path):
    return write_synthetic_dataset(
        tmp_path / "ds", n_episodes=4, length=12, recovery=(2,), failures=(3,)
    )
