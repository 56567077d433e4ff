//! Configuration text: `Config::parse` must never panic, and a file it
//! accepts must hold only finite numbers where the daemon computes with
//! them.
#![no_main]

use std::path::Path;

use formationd::config::Config;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(c) = Config::parse(text, Path::new("fuzz.toml")) else {
        return;
    };
    let f = &c.formation;
    let s = &f.shape;
    for x in [
        s.r_star, s.gamma, s.lambda, s.dr_in, s.dr_out, f.dr_avoid, f.gain, f.v_max,
    ] {
        assert!(x.is_finite(), "{f:?}");
    }
    let (spacing, _) = f.spacing_for(1);
    assert!(spacing.is_finite() && spacing > 0.0, "{f:?}");
    assert!(f.capacity().is_finite(), "{f:?}");
    if let Some(fl) = &c.flight {
        let d = &fl.daemon;
        for x in [
            d.rate_hz,
            d.takeoff_alt,
            d.climb_speed,
            d.position_timeout,
            d.hold_after,
            d.link_timeout,
        ] {
            assert!(x.is_finite(), "{d:?}");
        }
        for v in &fl.vehicles {
            if let Some(o) = v.offset {
                assert!(o.iter().all(|x| x.is_finite()), "{v:?}");
            }
        }
    }
});
