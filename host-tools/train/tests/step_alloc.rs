//! The closed-loop f32 step allocates nothing per tick once its buffers are
//! sized (first tick): counted by a global allocator in this test binary.
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::config::{ModelConfig, Variant};
use a3rnn_train::api::Trainable;
use a3rnn_train::model::A3Model;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        System.alloc(l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        System.realloc(p, l, n)
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        System.alloc_zeroed(l)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        System.dealloc(p, l)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The project's default dimensions (64-px image), every variant, blind ticks
/// and held frames on; the one test of this binary, so no other thread counts.
#[test]
fn a_tick_allocates_nothing_after_the_first() {
    for v in Variant::ALL {
        let mut model = A3Model::new(
            ModelConfig {
                variant: v,
                ..ModelConfig::default()
            },
            true,
        );
        model.blind_ticks = 3;
        model.blind_frames = true;
        let params = model.init(1);
        let img = model.cfg.img as usize;
        let frames: Vec<Vec<u8>> = (0..6u32)
            .map(|t| {
                (0..img * img * 3)
                    .map(|i| ((i as u32 * 31 + t * 7) % 253) as u8)
                    .collect()
            })
            .collect();
        let joints = [0.05f32; 8];
        let mut st = model.zero_state();
        let mut seen = 0usize;
        let mut probe = |_: Act, x: &[f32]| seen += x.len();
        model.forward_step(&params, &mut st, &frames[0], &joints, &mut probe);
        ALLOCS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        for f in &frames[1..] {
            model.forward_step(&params, &mut st, f, &joints, &mut probe);
        }
        // A new episode on the same buffers, first tick included.
        st.reset();
        for f in &frames {
            model.forward_step(&params, &mut st, f, &joints, &mut probe);
        }
        COUNTING.store(false, Ordering::SeqCst);
        let n = ALLOCS.load(Ordering::SeqCst);
        assert_eq!(n, 0, "{v:?}: {n} allocations in 11 ticks after the first");
        // The counter counts: `Trainable::step` hands out an owned copy of the view.
        COUNTING.store(true, Ordering::SeqCst);
        let view = model.step(&params, &mut st, &frames[0], &joints);
        COUNTING.store(false, Ordering::SeqCst);
        assert!(ALLOCS.load(Ordering::SeqCst) > 0 && !view.td_points.is_empty());
        assert!(seen > 0);
    }
}
