//! Model blob writer (format v1). Filled in with the blob format.
