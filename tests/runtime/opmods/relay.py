from tests.runtime.ops import Relay as OPERATOR  # noqa: F401
