import pytest
import warp as wp

wp.config.quiet = True
wp.init()

HAS_CUDA = wp.get_cuda_device_count() > 0
DEVICES = ["cpu"] + (["cuda:0"] if HAS_CUDA else [])


def pytest_collection_modifyitems(config, items):
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords and not HAS_CUDA:
            item.add_marker(skip)


@pytest.fixture(params=["cpu", pytest.param("cuda:0", marks=pytest.mark.gpu)])
def device(request):
    """Every physics test runs on the CPU, and on CUDA where a GPU is present."""
    return request.param
