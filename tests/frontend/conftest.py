"""Rendered camera sequences shared by the frontend tests (real renderer, real JPEG frames)."""

import pytest

from diacube.app.frontend_evaluation import RenderedRun, render_and_run


@pytest.fixture(scope="session")
def textured_sequence() -> RenderedRun:
    return render_and_run(12.0)
