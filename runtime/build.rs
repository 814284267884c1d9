//! Sets `cfg(a3_dsp)` when the target has the Armv7E-M DSP extension (SMLAD,
//! SXTAB16), so the kernels take their DSP paths there.
//!
//! Why not `cfg(target_feature = "dsp")`: Arm target features are unstable in
//! stable Rust, so that cfg is never set, not even for `thumbv7em-*`, whose
//! every core (M4, M7) has the extension. The target name is what is stable.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(a3_dsp)");
    println!("cargo::rerun-if-env-changed=TARGET");
    let target = std::env::var("TARGET").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let arm = std::env::var("CARGO_CFG_TARGET_ARCH").as_deref() == Ok("arm");
    if arm && (target.starts_with("thumbv7em-") || features.split(',').any(|f| f == "dsp")) {
        println!("cargo::rustc-cfg=a3_dsp");
    }
}
