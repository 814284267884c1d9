//! Pointwise activations. Backward passes read the forward *output* (every one
//! here is invertible in its sign or value), so no pre-activation is stored.
use super::Scalar;

/// The LeakyReLU slope of model.md (0.3, as EIPL): the runtime's, so trainer and
/// fixed-point step cannot disagree.
pub const LEAKY_SLOPE: f64 = a3rnn_runtime::fixed::LEAKY_SLOPE_F64;

/// In-place LeakyReLU.
pub fn leaky_relu<S: Scalar>(x: &mut [S]) {
    let a = S::from_f64(LEAKY_SLOPE);
    x.iter_mut().for_each(|v| {
        if *v < S::zero() {
            *v *= a
        }
    });
}
/// `dx = dy · lrelu'(x)`, from the output `y` (same sign as `x`), in place on `dy`.
pub fn leaky_relu_backward<S: Scalar>(y: &[S], dy: &mut [S]) {
    let a = S::from_f64(LEAKY_SLOPE);
    for (d, &v) in dy.iter_mut().zip(y) {
        if v < S::zero() {
            *d *= a
        }
    }
}
/// In-place ReLU.
pub fn relu<S: Scalar>(x: &mut [S]) {
    x.iter_mut().for_each(|v| *v = v.max(S::zero()));
}
/// ReLU backward from the output, in place on `dy`.
pub fn relu_backward<S: Scalar>(y: &[S], dy: &mut [S]) {
    for (d, &v) in dy.iter_mut().zip(y) {
        if v <= S::zero() {
            *d = S::zero()
        }
    }
}
/// σ(x) of one value.
pub fn sigmoid1<S: Scalar>(x: S) -> S {
    S::one() / (S::one() + (-x).exp())
}
/// In-place logistic sigmoid.
pub fn sigmoid<S: Scalar>(x: &mut [S]) {
    x.iter_mut().for_each(|v| *v = sigmoid1(*v));
}
/// Sigmoid backward from the output, in place on `dy`.
pub fn sigmoid_backward<S: Scalar>(y: &[S], dy: &mut [S]) {
    for (d, &v) in dy.iter_mut().zip(y) {
        *d *= v * (S::one() - v)
    }
}
/// In-place tanh.
pub fn tanh<S: Scalar>(x: &mut [S]) {
    x.iter_mut().for_each(|v| *v = v.tanh());
}
/// Tanh backward from the output, in place on `dy`.
pub fn tanh_backward<S: Scalar>(y: &[S], dy: &mut [S]) {
    for (d, &v) in dy.iter_mut().zip(y) {
        *d *= S::one() - v * v
    }
}
