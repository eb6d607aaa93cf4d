//! PNG by hand: CRC-32 (chunks), Adler-32 (zlib), deflate with fixed Huffman codes and LZ77 matches
//! from hash chains, and the file itself (signature, IHDR, IDAT, IEND) of 8-bit RGB with adaptive row
//! filters.

/// CRC-32 (IEEE, reflected, as PNG and zip use it).
pub fn crc32(data: &[u8]) -> u32 {
    crc32_update(0xFFFF_FFFF, data) ^ 0xFFFF_FFFF
}

fn crc32_update(mut crc: u32, data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (n, e) in t.iter_mut().enumerate() {
            let mut c = n as u32;
            for _ in 0..8 {
                c = if c & 1 == 1 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            }
            *e = c;
        }
        t
    });
    for &b in data {
        crc = table[((crc ^ b as u32) & 0xFF) as usize] ^ (crc >> 8);
    }
    crc
}

/// Adler-32 (the zlib trailer).
pub fn adler32(data: &[u8]) -> u32 {
    const MOD: u32 = 65521;
    let (mut a, mut b) = (1u32, 0u32);
    // 5552 bytes is the longest run whose sums cannot overflow a u32 before the reduction.
    for chunk in data.chunks(5552) {
        for &x in chunk {
            a += x as u32;
            b += a;
        }
        a %= MOD;
        b %= MOD;
    }
    b << 16 | a
}

/// Writes bits least significant first, as deflate packs them.
struct Bits {
    out: Vec<u8>,
    acc: u64,
    n: u32,
}

impl Bits {
    fn put(&mut self, value: u32, bits: u32) {
        self.acc |= (value as u64) << self.n;
        self.n += bits;
        while self.n >= 8 {
            self.out.push(self.acc as u8);
            self.acc >>= 8;
            self.n -= 8;
        }
    }

    /// A Huffman code, which deflate sends most significant bit first.
    fn code(&mut self, code: u32, bits: u32) {
        self.put(code.reverse_bits() >> (32 - bits), bits);
    }

    fn finish(mut self) -> Vec<u8> {
        if self.n > 0 {
            self.out.push(self.acc as u8);
        }
        self.out
    }
}

const LEN_BASE: [u16; 29] = [3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258];
const LEN_EXTRA: [u8; 29] = [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0];
const DIST_BASE: [u16; 30] = [
    1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769, 1025, 1537, 2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577,
];
const DIST_EXTRA: [u8; 30] = [0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13];

fn literal(bits: &mut Bits, sym: u32) {
    match sym {
        0..=143 => bits.code(0x30 + sym, 8),
        144..=255 => bits.code(0x190 + sym - 144, 9),
        256..=279 => bits.code(sym - 256, 7),
        _ => bits.code(0xC0 + sym - 280, 8),
    }
}

fn matched(bits: &mut Bits, len: usize, dist: usize) {
    let k = LEN_BASE.iter().rposition(|&b| len >= b as usize).expect("length >= 3");
    literal(bits, 257 + k as u32);
    bits.put((len - LEN_BASE[k] as usize) as u32, LEN_EXTRA[k] as u32);
    let d = DIST_BASE.iter().rposition(|&b| dist >= b as usize).expect("distance >= 1");
    bits.code(d as u32, 5);
    bits.put((dist - DIST_BASE[d] as usize) as u32, DIST_EXTRA[d] as u32);
}

const WINDOW: usize = 1 << 15;
const MAX_MATCH: usize = 258;
const MAX_CHAIN: usize = 48;
const HASH_BITS: u32 = 15;
const NONE: u32 = u32::MAX;

/// Raw deflate (RFC 1951) of `data`: one final block with the fixed Huffman codes, and LZ77 matches
/// (up to 258 bytes back to 32 KiB) found through hash chains of 3-byte prefixes.
pub fn deflate(data: &[u8]) -> Vec<u8> {
    let mut bits = Bits { out: Vec::with_capacity(data.len() / 8 + 16), acc: 0, n: 0 };
    bits.put(1, 1); // BFINAL
    bits.put(1, 2); // BTYPE = 01, fixed codes
    let hash = |i: usize| (u32::from_le_bytes([data[i], data[i + 1], data[i + 2], 0]).wrapping_mul(0x9E37_79B1) >> (32 - HASH_BITS)) as usize;
    let mut head = vec![NONE; 1 << HASH_BITS];
    let mut prev = vec![NONE; WINDOW];
    let insert = |i: usize, head: &mut [u32], prev: &mut [u32]| {
        if i + 3 <= data.len() {
            let h = hash(i);
            prev[i % WINDOW] = head[h];
            head[h] = i as u32;
        }
    };
    let mut i = 0;
    while i < data.len() {
        let (mut best_len, mut best_dist) = (0, 0);
        if i + 3 <= data.len() {
            let limit = MAX_MATCH.min(data.len() - i);
            let mut cand = head[hash(i)];
            let mut chain = 0;
            while cand != NONE && chain < MAX_CHAIN {
                let j = cand as usize;
                if i - j > WINDOW - 1 {
                    break;
                }
                if data[j + best_len.min(limit - 1)] == data[i + best_len.min(limit - 1)] {
                    let len = data[j..j + limit].iter().zip(&data[i..i + limit]).take_while(|(a, b)| a == b).count();
                    if len > best_len {
                        (best_len, best_dist) = (len, i - j);
                        if len == limit {
                            break;
                        }
                    }
                }
                let next = prev[j % WINDOW];
                // The slot may have been reused by a newer position: chains only run backwards.
                if next == NONE || next as usize >= j {
                    break;
                }
                cand = next;
                chain += 1;
            }
        }
        if best_len >= 3 {
            matched(&mut bits, best_len, best_dist);
            for k in i..i + best_len {
                insert(k, &mut head, &mut prev);
            }
            i += best_len;
        } else {
            literal(&mut bits, data[i] as u32);
            insert(i, &mut head, &mut prev);
            i += 1;
        }
    }
    literal(&mut bits, 256);
    bits.finish()
}

/// A zlib stream (RFC 1950): header, [`deflate`] and the Adler-32 of `data`.
pub fn zlib(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0x78, 0x01]; // 32 KiB window, no dictionary, (0x7801 % 31 == 0)
    out.extend(deflate(data));
    out.extend(adler32(data).to_be_bytes());
    out
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend((data.len() as u32).to_be_bytes());
    out.extend(kind);
    out.extend(data);
    out.extend((crc32_update(crc32_update(0xFFFF_FFFF, kind), data) ^ 0xFFFF_FFFF).to_be_bytes());
}

fn paeth(a: u8, b: u8, c: u8) -> u8 {
    let p = a as i16 + b as i16 - c as i16;
    let (pa, pb, pc) = ((p - a as i16).abs(), (p - b as i16).abs(), (p - c as i16).abs());
    if pa <= pb && pa <= pc {
        a
    } else if pb <= pc {
        b
    } else {
        c
    }
}

/// A PNG file of 8-bit RGB pixels (`rgb` row by row, 3 bytes a pixel). Each row takes the filter
/// (none, sub, up, average, Paeth) with the smallest sum of absolute filtered bytes.
pub fn encode_png(width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    let stride = width as usize * 3;
    assert_eq!(rgb.len(), stride * height as usize, "{width} x {height} RGB");
    let mut raw = Vec::with_capacity((stride + 1) * height as usize);
    let zero = vec![0u8; stride];
    let mut row = vec![0u8; stride];
    for y in 0..height as usize {
        let cur = &rgb[y * stride..(y + 1) * stride];
        let up = if y == 0 { &zero[..] } else { &rgb[(y - 1) * stride..y * stride] };
        let (mut best, mut best_cost) = (0u8, u64::MAX);
        for f in 0..5u8 {
            filter(f, cur, up, &mut row);
            let cost: u64 = row.iter().map(|&b| (b as i8).unsigned_abs() as u64).sum();
            if cost < best_cost {
                (best, best_cost) = (f, cost);
            }
        }
        filter(best, cur, up, &mut row);
        raw.push(best);
        raw.extend_from_slice(&row);
    }
    let mut out = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    let mut ihdr = Vec::with_capacity(13);
    ihdr.extend(width.to_be_bytes());
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]); // 8 bits, truecolour, deflate, adaptive filtering, no interlace
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &zlib(&raw));
    chunk(&mut out, b"IEND", &[]);
    out
}

fn filter(f: u8, cur: &[u8], up: &[u8], out: &mut [u8]) {
    const BPP: usize = 3;
    for i in 0..cur.len() {
        let a = if i >= BPP { cur[i - BPP] } else { 0 };
        let c = if i >= BPP { up[i - BPP] } else { 0 };
        let b = up[i];
        out[i] = cur[i].wrapping_sub(match f {
            0 => 0,
            1 => a,
            2 => b,
            3 => ((a as u16 + b as u16) / 2) as u8,
            _ => paeth(a, b, c),
        });
    }
}
