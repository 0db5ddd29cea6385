from tests.runtime.ops import Ticker as OPERATOR  # noqa: F401
