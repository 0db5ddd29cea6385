from tests.runtime.ops import Failing as OPERATOR  # noqa: F401
