//! Fixed-point kernels, one per file, named by operation and data type
//! (CMSIS-NN style). Each is a plain reference kernel tested against an f64
//! reference; error bounds are stated in each file's docs and test names.
