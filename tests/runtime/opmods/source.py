from tests.runtime.ops import Source as OPERATOR  # noqa: F401
