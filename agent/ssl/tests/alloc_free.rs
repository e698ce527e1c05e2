//! Pushing samples must not allocate once the localiser is built: a counting global allocator in this test
//! binary (its own process, so no other test's allocations interfere) watches the per-frame path.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use af_ssl::synth::{add_sensor_noise, plane_wave, speech_like};
use af_ssl::{ArrayGeometry, FrameStatus, Localizer, SslConfig};

struct Counting;

static ARMED: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ARMED.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ARMED.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn per_frame_processing_does_not_allocate() {
    let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
    let mut src = vec![0.0; 4800];
    src.extend(speech_like(2.0, 16000.0, 9));
    let mut x = plane_wave(&g, 75.0, &src, 16000.0, 343.0);
    add_sensor_noise(&mut x, 0.01, 3);
    let interleaved: Vec<f32> = (0..x[0].len()).flat_map(|t| x.iter().map(move |c| c[t] as f32)).collect();
    // The tracker (off by default) too: it must not allocate per frame either.
    let mut cfg = SslConfig::default();
    cfg.tracker.enabled = true;
    let mut loc = Localizer::new(g, cfg).unwrap();
    let (mut frames, mut updated, mut peaks) = (0usize, 0usize, 0usize);
    ARMED.store(true, Ordering::SeqCst);
    // Odd chunk sizes so frames complete mid-chunk.
    for chunk in interleaved.chunks(7 * 333) {
        loc.push_interleaved(chunk, |f| {
            frames += 1;
            updated += (f.status == FrameStatus::Updated) as usize;
            peaks += f.peaks().len();
        })
        .unwrap();
    }
    ARMED.store(false, Ordering::SeqCst);
    let n = ALLOCS.load(Ordering::SeqCst);
    assert!(updated > 50 && peaks > 50, "the run must exercise the full pipeline ({updated} updates, {peaks} peaks)");
    assert_eq!(n, 0, "{n} allocations while processing {frames} frames");
}
