"""The `tool` fixture: the script a test module names in its `TOOL` path, imported as a module."""

import importlib.util

import pytest


@pytest.fixture(scope="module")
def tool(request):
    path = request.module.TOOL
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
