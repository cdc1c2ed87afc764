//! The Create 2 OI stream decoder on arbitrary serial bytes, in arbitrary chunks, with the
//! driver's expected packet list and with none; every frame it emits must fill a sample.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reckon_serial_driver::oi;

fuzz_target!(|data: &[u8]| {
    let Some((&split, rest)) = data.split_first() else {
        return;
    };
    let mut decoders = [
        oi::StreamDecoder::new(),
        oi::StreamDecoder::expecting(&[7, 19, 20, 43, 44, 21, 22, 23, 25, 26]),
    ];
    for decoder in &mut decoders {
        // Two chunks, cut where the first byte says.
        let cut = (split as usize).min(rest.len());
        for chunk in [&rest[..cut], &rest[cut..]] {
            decoder.push(chunk, |values| {
                let mut sample = reckon_ipc_types::Create2Sensors::default();
                oi::fill_sensors(values, &mut sample);
            });
        }
        let _ = decoder.stats();
    }
    // One packet body decoded on its own.
    let mut values = oi::PacketValues::default();
    if let Some((&id, body)) = rest.split_first() {
        let _ = values.decode_packet(id, body);
        let _ = oi::packet_size(id);
        let _ = oi::group_members(id);
    }
});
