//! CRC-8 SAE J1850 as used by AUTOSAR E2E Profiles 1/11.
//!
//! Parameters: polynomial `0x1D`, initial value `0xFF`, final XOR `0xFF`,
//! no reflection (identical to AUTOSAR `Crc_CalculateCRC8` with
//! `Crc_StartValue8 = 0xFF`, `Crc_IsFirstCall = TRUE`). The check value over
//! the ASCII string `"123456789"` is `0x4B`.

/// Polynomial of CRC-8 SAE J1850 (`x^8 + x^4 + x^3 + x^2 + 1`).
pub const CRC8_POLY: u8 = 0x1D;
/// Initial value (and final XOR value) of CRC-8 SAE J1850.
pub const CRC8_INIT: u8 = 0xFF;
/// Final XOR value of CRC-8 SAE J1850.
pub const CRC8_XOR_OUT: u8 = 0xFF;
/// CRC-8 SAE J1850 check value over the ASCII bytes `"123456789"`.
pub const CRC8_CHECK: u8 = 0x4B;

/// Byte-wise lookup table for [`CRC8_POLY`], built at compile time.
const TABLE: [u8; 256] = build_table();

const fn build_table() -> [u8; 256] {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ CRC8_POLY
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

/// Feeds `data` into a running (not yet final-XORed) CRC register.
const fn update(mut reg: u8, data: &[u8]) -> u8 {
    let mut i = 0;
    while i < data.len() {
        reg = TABLE[(reg ^ data[i]) as usize];
        i += 1;
    }
    reg
}

/// CRC-8 SAE J1850 of `data` (init `0xFF`, final XOR `0xFF`).
///
/// ```
/// assert_eq!(can_protocol::crc8_sae_j1850(b"123456789"), 0x4B);
/// ```
pub const fn crc8_sae_j1850(data: &[u8]) -> u8 {
    update(CRC8_INIT, data) ^ CRC8_XOR_OUT
}

/// E2E CRC of a classic-CAN payload.
///
/// Computed like AUTOSAR E2E Profile 1 with `DataIDMode = BOTH` (and Profile
/// 11 `BOTH`): one CRC-8 SAE J1850 run over the data ID low byte, the data ID
/// high byte and then the payload bytes `1..8` (everything but the CRC byte,
/// which is byte 0). The result is what goes into byte 0.
pub const fn e2e_crc(data_id: u16, payload: &[u8; 8]) -> u8 {
    let id = data_id.to_le_bytes();
    let reg = update(CRC8_INIT, &id);
    let (_, rest) = payload.split_at(1);
    update(reg, rest) ^ CRC8_XOR_OUT
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plain bit-by-bit reference implementation.
    fn crc8_bitwise(data: &[u8]) -> u8 {
        let mut crc = 0xFFu8;
        for &b in data {
            crc ^= b;
            for _ in 0..8 {
                crc = if crc & 0x80 != 0 {
                    (crc << 1) ^ 0x1D
                } else {
                    crc << 1
                };
            }
        }
        crc ^ 0xFF
    }

    #[test]
    fn check_value() {
        assert_eq!(crc8_sae_j1850(b"123456789"), 0x4B);
        assert_eq!(crc8_bitwise(b"123456789"), 0x4B);
    }

    #[test]
    fn autosar_reference_vectors() {
        // From the AUTOSAR CRC library specification (SWS_Crc, CRC8 SAE J1850).
        assert_eq!(crc8_sae_j1850(&[0x00, 0x00, 0x00, 0x00]), 0x59);
        assert_eq!(crc8_sae_j1850(&[0xF2, 0x01, 0x83]), 0x37);
        assert_eq!(crc8_sae_j1850(&[0x0F, 0xAA, 0x00, 0x55]), 0x79);
        assert_eq!(crc8_sae_j1850(&[0x00, 0xFF, 0x55, 0x11]), 0xB8);
        assert_eq!(
            crc8_sae_j1850(&[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF]),
            0xCB
        );
        assert_eq!(crc8_sae_j1850(&[0x92, 0x6B, 0x55]), 0x8C);
        assert_eq!(crc8_sae_j1850(&[0xFF, 0xFF, 0xFF, 0xFF]), 0x74);
    }

    #[test]
    fn table_matches_bitwise() {
        let mut buf = [0u8; 3];
        for a in 0..=255u8 {
            buf[0] = a;
            buf[1] = a.wrapping_mul(37);
            buf[2] = !a;
            assert_eq!(crc8_sae_j1850(&buf), crc8_bitwise(&buf));
        }
    }

    #[test]
    fn e2e_crc_is_crc_over_id_and_payload_tail() {
        let payload = [0xAB, 0x13, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77];
        let id: u16 = 0x4810;
        let flat = [0x10, 0x48, 0x13, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77];
        assert_eq!(e2e_crc(id, &payload), crc8_bitwise(&flat));
        // Byte 0 (the CRC slot) does not influence the CRC.
        let mut p2 = payload;
        p2[0] = 0x00;
        assert_eq!(e2e_crc(id, &payload), e2e_crc(id, &p2));
        // The data ID does.
        assert_ne!(e2e_crc(id, &payload), e2e_crc(id ^ 0x0100, &payload));
        assert_ne!(e2e_crc(id, &payload), e2e_crc(id ^ 0x0001, &payload));
    }

    #[test]
    fn detects_every_single_and_double_bit_flip() {
        let payload = [0x00, 0x35, 0x80, 0x7F, 0x01, 0xFE, 0x10, 0xC3];
        let id = 0x4800;
        let good = e2e_crc(id, &payload);
        for bit in 8..64 {
            let mut p = payload;
            p[bit / 8] ^= 1 << (bit % 8);
            assert_ne!(e2e_crc(id, &p), good, "single flip of bit {bit} undetected");
            for bit2 in (bit + 1)..64 {
                let mut q = p;
                q[bit2 / 8] ^= 1 << (bit2 % 8);
                assert_ne!(
                    e2e_crc(id, &q),
                    good,
                    "double flip of bits {bit},{bit2} undetected"
                );
            }
        }
    }
}
