//! CRC-16 of Protocol 2.0: polynomial 0x8005, initial value 0, MSB first, no final XOR
//! (the CRC-16/UMTS parameters). It covers every byte from the header to the last parameter,
//! after byte stuffing.

/// One table entry per byte value, computed at compile time so that the no_std core needs no
/// initialisation and the hot path is one lookup per byte.
const TABLE: [u16; 256] = {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

/// Continues a running CRC over `bytes`. Start from 0.
#[inline]
pub fn update(mut crc: u16, bytes: &[u8]) -> u16 {
    for &b in bytes {
        crc = (crc << 8) ^ TABLE[(((crc >> 8) as u8) ^ b) as usize];
    }
    crc
}

/// CRC of a whole byte slice.
#[inline]
pub fn checksum(bytes: &[u8]) -> u16 {
    update(0, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-at-a-time reference, written straight from the polynomial, to check the table.
    fn bitwise(bytes: &[u8]) -> u16 {
        let mut crc: u16 = 0;
        for &b in bytes {
            crc ^= (b as u16) << 8;
            for _ in 0..8 {
                crc = if crc & 0x8000 != 0 {
                    (crc << 1) ^ 0x8005
                } else {
                    crc << 1
                };
            }
        }
        crc
    }

    #[test]
    fn standard_check_value() {
        // CRC-16/UMTS check value for the ASCII digits 1..9.
        assert_eq!(checksum(b"123456789"), 0xFEE8);
    }

    #[test]
    fn table_matches_bitwise_reference() {
        let data: [u8; 64] = core::array::from_fn(|i| (i as u8).wrapping_mul(37).wrapping_add(11));
        for n in 0..data.len() {
            assert_eq!(checksum(&data[..n]), bitwise(&data[..n]));
        }
    }

    #[test]
    fn update_is_incremental() {
        let data = b"\xFF\xFF\xFD\x00\x01\x03\x00\x01";
        assert_eq!(update(update(0, &data[..3]), &data[3..]), checksum(data));
    }
}
