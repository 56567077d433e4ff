//! The Python interpreter of the interop environment (pymavlink), shared by
//! the interop tests. A missing environment fails the test with what to do:
//! it never skips silently.

/// The interpreter `./test.sh` exports as `FORMATIOND_PYTHON`, checked to
/// import pymavlink.
pub fn python() -> String {
    let py = std::env::var("FORMATIOND_PYTHON").unwrap_or_else(|_| {
        panic!(
            "FORMATIOND_PYTHON is not set: run the tests with ./test.sh, which creates .venv with \
             pymavlink 2.4.50, or set FORMATIOND_PYTHON to a Python that has `pip install pymavlink==2.4.50`"
        )
    });
    let ok = std::process::Command::new(&py)
        .args(["-c", "import pymavlink"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "{py} cannot import pymavlink: run ./test.sh or `{py} -m pip install pymavlink==2.4.50`"
    );
    py
}
