//! Reads struct member offsets out of SPIR-V, so host mirrors of shared
//! structs can be tested against what the compiler actually laid out.

const OP_NAME: u32 = 5;
const OP_MEMBER_DECORATE: u32 = 72;
const DECORATION_OFFSET: u32 = 35;
const MAGIC: u32 = 0x0723_0203;

/// The `Offset` decorations of the members of the struct type named `name`
/// (by `OpName`), in member order; `None` when the SPIR-V holds no such
/// struct with offsets. When several types share the name (e.g. a struct
/// used in two blocks), their layouts must agree or `None` is returned.
pub fn member_offsets(spirv: &[u8], name: &str) -> Option<Vec<u32>> {
    let words: Vec<u32> = spirv
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if words.first() != Some(&MAGIC) {
        return None;
    }
    let mut ids = Vec::new();
    let mut offsets: std::collections::BTreeMap<u32, Vec<(u32, u32)>> = Default::default();
    let mut i = 5;
    while i < words.len() {
        let count = (words[i] >> 16) as usize;
        let op = words[i] & 0xffff;
        if count == 0 || i + count > words.len() {
            return None;
        }
        let ins = &words[i + 1..i + count];
        match op {
            OP_NAME if decode_string(&ins[1..]) == name => ids.push(ins[0]),
            OP_MEMBER_DECORATE if ins.len() >= 4 && ins[2] == DECORATION_OFFSET => {
                offsets.entry(ins[0]).or_default().push((ins[1], ins[3]));
            }
            _ => {}
        }
        i += count;
    }
    let mut layouts = ids.iter().filter_map(|id| offsets.get(id)).map(|m| {
        let mut m = m.clone();
        m.sort_unstable();
        m.into_iter().map(|(_, off)| off).collect::<Vec<u32>>()
    });
    let first = layouts.next()?;
    layouts.all(|l| l == first).then_some(first)
}

fn decode_string(words: &[u32]) -> String {
    let bytes: Vec<u8> = words
        .iter()
        .flat_map(|w| w.to_le_bytes())
        .take_while(|&b| b != 0)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}
