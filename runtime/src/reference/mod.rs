//! The f32 reference path of the same kernels, so a device (or a test) can
//! compare the fixed-point result against float.
pub mod activations;
pub mod attention;
pub mod conv2d;
pub mod dense;
pub mod layernorm;
pub mod lstm;
pub mod softmax;
pub mod spatial_softmax;
