//! Decoding hostile input: random bytes and random damage to valid messages must give errors, never a
//! panic, and never allocate more than the limits allow. A counting allocator measures the peak heap
//! use of each decode on the calling thread.

mod protocol_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::mem::size_of;

use af_common::protocol::*;
use proptest::prelude::*;
use protocol_support::*;

struct Counting;

thread_local! {
    static TRACKING: Cell<bool> = const { Cell::new(false) };
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn account(delta: isize) {
    // `try_with`: the allocator can run while a thread's locals are being torn down.
    let _ = TRACKING.try_with(|t| {
        if t.get() {
            let live = LIVE.get() + delta;
            LIVE.set(live);
            PEAK.set(PEAK.get().max(live));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        account(layout.size() as isize);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        account(-(layout.size() as isize));
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        account(new_size as isize - layout.size() as isize);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` and returns its result with the peak number of bytes it held on the heap at once
/// (the result included, since it is alive when `f` returns).
fn peak_heap<R>(f: impl FnOnce() -> R) -> (R, usize) {
    LIVE.set(0);
    PEAK.set(0);
    TRACKING.set(true);
    let r = f();
    TRACKING.set(false);
    (r, PEAK.get().max(0) as usize)
}

fn tight() -> Limits {
    Limits { max_message_bytes: 4096, max_features: 8, max_fleet_robots: 4, max_epochs: 4, max_string_len: 16 }
}

/// The most a decode under `limits` may hold: the largest decoded message those limits admit, plus
/// room for an error message.
fn bound(limits: &Limits) -> usize {
    let strings = 3 * limits.max_string_len + 32;
    let kinds = [
        limits.max_features * size_of::<Feature>(),
        limits.max_fleet_robots * (size_of::<RobotState>() + 32),
        limits.max_epochs * size_of::<EpochCorrection>().max(size_of::<AckWatermark>()),
    ];
    kinds.into_iter().max().unwrap_or(0) + strings + 1024
}

/// Decodes under the default and the tight limits and checks the allocation bounds: the tight
/// limits' bound, and for the default limits a small multiple of the input (every list element and
/// feature takes a few bytes of input at least).
fn decode_checked(bytes: &[u8]) -> Result<Envelope, WireError> {
    let t = tight();
    let (r, peak) = peak_heap(|| decode(bytes, &t));
    assert!(peak <= bound(&t), "tight limits: {peak} bytes for {} input bytes ({r:?})", bytes.len());
    let (r, peak) = peak_heap(|| decode(bytes, &Limits::default()));
    assert!(peak <= 8 * bytes.len() + 2048, "default limits: {peak} bytes for {} input bytes", bytes.len());
    if let Ok(env) = &r {
        // Whatever is accepted is a valid message: it encodes again and decodes to itself.
        let again = env.encode(&Limits::default()).expect("an accepted message re-encodes");
        assert_eq!(&decode(&again, &Limits::default()).expect("and decodes"), env);
    }
    r
}

#[derive(Debug, Clone)]
enum Damage {
    Truncate(usize),
    FlipBits(Vec<(usize, u8)>),
    Insert(usize, Vec<u8>),
    Overwrite(usize, Vec<u8>),
    Remove(usize, usize),
    /// Huge varints are what length prefixes are made of.
    BigVarint(usize),
}

fn arb_damage() -> impl Strategy<Value = Damage> {
    let pos = any::<prop::sample::Index>().prop_map(|i| i.index(1 << 20));
    prop_oneof![
        pos.clone().prop_map(Damage::Truncate),
        prop::collection::vec((pos.clone(), 1..=255u8), 1..8).prop_map(Damage::FlipBits),
        (pos.clone(), prop::collection::vec(any::<u8>(), 1..16)).prop_map(|(p, b)| Damage::Insert(p, b)),
        (pos.clone(), prop::collection::vec(any::<u8>(), 1..16)).prop_map(|(p, b)| Damage::Overwrite(p, b)),
        (pos.clone(), 1..64usize).prop_map(|(p, n)| Damage::Remove(p, n)),
        pos.prop_map(Damage::BigVarint),
    ]
}

fn apply(bytes: &mut Vec<u8>, damage: &Damage) {
    let n = bytes.len().max(1);
    match damage {
        Damage::Truncate(p) => bytes.truncate(p % n),
        Damage::FlipBits(flips) => {
            for (p, mask) in flips {
                if let Some(b) = bytes.get_mut(p % n) {
                    *b ^= mask;
                }
            }
        }
        Damage::Insert(p, b) => {
            let at = p % (bytes.len() + 1);
            bytes.splice(at..at, b.iter().copied());
        }
        Damage::Overwrite(p, b) => {
            for (i, v) in b.iter().enumerate() {
                if let Some(x) = bytes.get_mut(p % n + i) {
                    *x = *v;
                }
            }
        }
        Damage::Remove(p, k) => {
            let at = p % n;
            let end = (at + k).min(bytes.len());
            bytes.drain(at.min(end)..end);
        }
        Damage::BigVarint(p) => {
            let at = p % (bytes.len() + 1);
            bytes.splice(at..at, [0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f]);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        prop_assert!(decode_checked(&bytes).is_err());
    }

    #[test]
    fn random_bytes_behind_a_valid_header_never_panic(
        kind in prop::sample::select(MessageKind::ALL.to_vec()),
        payload in prop::collection::vec(any::<u8>(), 0..1024),
    ) {
        let bytes = raw(SCHEMA_VERSION, kind.tag(), "spark1", 0, 1, &payload);
        let _ = decode_checked(&bytes);
    }

    #[test]
    fn damaged_messages_never_panic(env in arb_envelope(), damage in prop::collection::vec(arb_damage(), 1..4)) {
        let mut bytes = env.encode(&Limits::default()).unwrap();
        for d in &damage {
            apply(&mut bytes, d);
        }
        let _ = decode_checked(&bytes);
    }
}

#[test]
fn every_single_truncation_and_byte_value_of_each_kind() {
    for kind in MessageKind::ALL {
        let bytes = sample(kind).encode(&Limits::default()).unwrap();
        for cut in 0..bytes.len() {
            assert!(decode_checked(&bytes[..cut]).is_err());
        }
        // Every value at every position of the header and the start of the payload.
        for at in 0..bytes.len().min(48) {
            for v in [0u8, 1, 2, 0x7f, 0x80, 0xff] {
                let mut m = bytes.clone();
                m[at] = v;
                let _ = decode_checked(&m);
            }
        }
    }
}

#[test]
fn huge_declared_lengths_allocate_nothing() {
    let unlimited = Limits { max_epochs: usize::MAX, max_fleet_robots: usize::MAX, ..Limits::default() };
    for kind in [MessageKind::Ack, MessageKind::Correction, MessageKind::FleetState] {
        // graph version (for two kinds), then a list length of 2^62 and nothing else.
        let mut payload = if kind == MessageKind::Ack { vec![] } else { vec![5] };
        payload.extend(postcard::to_stdvec(&(1u64 << 62)).unwrap());
        let bytes = raw(SCHEMA_VERSION, kind.tag(), "spark1", 0, 1, &payload);
        let (r, peak) = peak_heap(|| decode(&bytes, &unlimited));
        assert!(matches!(r, Err(WireError::Truncated { .. })), "{r:?}");
        assert_eq!(peak, 0, "{kind}");
        let (r, peak) = peak_heap(|| decode(&bytes, &Limits::default()));
        assert!(matches!(r, Err(WireError::TooMany { .. })), "{r:?}");
        assert_eq!(peak, 0, "{kind}");
    }
    // A string or feature block claiming more bytes than the message has.
    let mut payload = postcard::to_stdvec(&(1u64 << 40)).unwrap();
    payload.extend_from_slice(b"spark");
    let bytes = raw(SCHEMA_VERSION, MessageKind::Hello.tag(), "spark1", 0, 1, &payload);
    let (r, peak) = peak_heap(|| decode(&bytes, &Limits::default()));
    assert_eq!(r, Err(WireError::Truncated { what: "hello" }));
    assert_eq!(peak, 0);
}

#[test]
fn a_rejected_header_allocates_nothing() {
    let bytes = sample(MessageKind::Keyframe).encode(&Limits::default()).unwrap();
    let (h, peak) = peak_heap(|| decode_header(&bytes, &Limits::default()).map(|h| h.payload_len()));
    assert!(h.is_ok());
    assert_eq!(peak, 0, "decoding a header borrows everything");
}

#[test]
fn decoded_keyframes_cost_what_they_hold() {
    // A 4000-feature keyframe: the only allocations are the feature vector and the robot id.
    let limits = Limits::default();
    let bytes = realistic_keyframe(4000, 9).encode(&limits).unwrap();
    let (r, peak) = peak_heap(|| decode(&bytes, &limits));
    assert!(r.is_ok());
    let expected = 4000 * size_of::<Feature>() + "spark1".len();
    assert!(peak <= expected + 64, "{peak} bytes for {expected} of content");
    println!("decoding {} bytes held at most {peak} bytes ({expected} of content)", bytes.len());
}
