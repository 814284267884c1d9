//! The f32 reference path of the same kernels, so a device (or a test) can
//! compare the fixed-point result against float.
