//! The committed default model (`models/default/`) is what it says it is: the
//! blob parses and plans, and it is the quantization of the committed
//! checkpoint. Re-quantizing needs the calibration demonstrations
//! (`runs/demos.mcap`, 24 MB, not committed): with them `a3 quantize` gives the
//! same bytes (`cmp`, README). Here, without them, the checkpoint is
//! re-quantized with a synthetic calibration: every part of the blob that does
//! not depend on activation ranges — header, config, recipe, joint bounds and
//! the joint I/O's input side, every int8 weight tensor — must be byte-identical; what does
//! depend on them (int32 biases, per-channel multipliers and shifts, int16
//! tables stored at an activation's scale such as the BU embedding) is counted,
//! not compared.
use a3rnn_data::blob_writer::{write_blob, AlignedBlob};
use a3rnn_quantize::{build_spec, calibrate, choose_formats};
use a3rnn_runtime::blob::{Data, Kind};
use a3rnn_runtime::step::Plan;
use a3rnn_tests::repo;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::{synthetic_episodes, A3Model};

#[test]
fn the_committed_blob_parses_plans_and_is_the_quantization_of_the_committed_checkpoint() {
    let dir = repo().join("models/default");
    let committed = AlignedBlob::read(&dir.join("model.a3b")).unwrap();
    let blob = committed.parse().expect("the committed blob parses");
    Plan::new(&blob).expect("the step can run it");

    let ckpt = Checkpoint::load(&dir.join("ckpt.safetensors")).unwrap();
    let (model, params) = A3Model::from_checkpoint(&ckpt).unwrap();
    assert_eq!(
        *blob.config(),
        model.cfg,
        "the blob is of the checkpoint's model"
    );
    let eps = synthetic_episodes(64, 8, 2, 5);
    let refs: Vec<_> = eps.iter().collect();
    let cal = calibrate(&model, &params, &ckpt.bounds, &refs, || {});
    let fmt = choose_formats(&model, &cal).unwrap();
    let bytes = write_blob(&build_spec(&model, &params, &ckpt.bounds, &fmt).unwrap()).unwrap();
    let again = AlignedBlob::from_bytes(&bytes);
    let again = again.parse().unwrap();

    assert_eq!(blob.bounds(), again.bounds(), "joint bounds");
    // The joint I/O table's input side comes from the bounds alone; its output
    // requantization from the joint head's calibrated scale.
    for (d, (a, b)) in blob.joint_io().iter().zip(again.joint_io()).enumerate() {
        assert_eq!(
            (a.in_offset, a.in_rq, a.out_offset),
            (b.in_offset, b.in_rq, b.out_offset),
            "joint I/O of dim {d}"
        );
    }
    assert_eq!(
        blob.recipe(),
        again.recipe(),
        "recipe (blind ticks and frames)"
    );
    assert_eq!(blob.tensor_count(), again.tensor_count(), "tensor table");
    let (mut weights, mut weight_bytes, mut calibrated) = (0, 0, 0);
    for t in blob.tensors() {
        let u = again
            .tensor(t.param, t.kind)
            .unwrap_or_else(|| panic!("{:?} {:?} missing", t.param, t.kind));
        assert_eq!(t.shape, u.shape, "{:?} {:?}", t.param, t.kind);
        match (t.kind, &t.data, &u.data) {
            (Kind::Values, Data::I8(a), Data::I8(b)) => {
                assert_eq!(a, b, "int8 weights of {:?} differ", t.param);
                weights += 1;
                weight_bytes += a.len();
            }
            _ => calibrated += 1,
        }
    }
    eprintln!(
        "default model: {weights} weight tensors ({weight_bytes} of {} bytes) byte-identical to the checkpoint's re-quantization; \
         {calibrated} calibration-dependent tensors (biases, multipliers, shifts, int16 tables) not compared",
        blob.total_len()
    );
    assert!(
        weights >= 20 && 2 * weight_bytes > blob.total_len(),
        "only {weights} weight tensors ({weight_bytes} bytes) compared: the check would say little"
    );
}
