# Used as a test body when a parity prerequisite is missing: fail loudly instead of skipping.
message(FATAL_ERROR "${MSG}")
