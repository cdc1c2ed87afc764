//! The Arduino ASCII line parser on arbitrary bytes and lines.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reckon_serial_driver::ascii;

fuzz_target!(|data: &[u8]| {
    let mut reader = ascii::LineReader::new();
    reader.push(data, |_sample| {});
    reader.restart();
    reader.push(data, |_sample| {});
    if let Ok(text) = std::str::from_utf8(data) {
        for line in text.lines() {
            let _ = ascii::parse_line(line);
        }
    }
});
