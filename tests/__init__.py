import pytest

# The helpers assert too (a response's status, a stream's hello): pytest explains their failures
# as it does a test's own only in modules registered before they are imported.
pytest.register_assert_rewrite("tests.helpers")
