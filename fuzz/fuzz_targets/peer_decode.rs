//! Peer datagrams: `peerwire::decode`, without a key and with one (the
//! first byte picks; with a key, the next 32 bytes are it, so that a
//! fuzzer-built frame can also pass the signature check), must never panic
//! and every accepted report must be finite and on the roster rules.
#![no_main]

use std::time::Duration;

use formationd::peerwire::{decode, PeerPolicy, ReplayGuard};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let (policy, datagram) = if mode & 1 == 1 && rest.len() >= 32 {
        let mut key = [0u8; 32];
        key.copy_from_slice(&rest[..32]);
        (
            PeerPolicy {
                key: Some(key),
                roster: None,
            },
            &rest[32..],
        )
    } else {
        (PeerPolicy::default(), rest)
    };
    let mut replay = ReplayGuard::new();
    // A clock near the signing epoch and one far later.
    for now_unix in [
        Duration::from_secs(1_420_070_500),
        Duration::from_secs(1_900_000_000),
    ] {
        for r in decode(datagram, &policy, &mut replay, now_unix) {
            if let Ok(rep) = r {
                assert!(rep.pos.iter().all(|x| x.is_finite()), "{rep:?}");
                assert!(rep.vel.iter().all(|x| x.is_finite()), "{rep:?}");
                assert!(rep.sysid != 0);
                assert_eq!(rep.verified, policy.key.is_some());
            }
        }
    }
    // Every frame yields at most one outcome.
    assert!(
        decode(datagram, &policy, &mut ReplayGuard::new(), Duration::ZERO).len() <= datagram.len()
    );
});
