//! Images (`Image::decode`, header and pixels): never panics, never allocates from a length
//! field beyond the input; a decoded image re-encodes to bytes that decode to it.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::image::Image;

fuzz_target!(|data: &[u8]| {
    if let Ok((img, used)) = Image::decode_prefix(data) {
        assert!(used <= data.len());
        let bytes = img.to_bytes();
        assert_eq!(bytes.len(), img.encoded_len());
        let again = Image::decode(&bytes).expect("our own encoding decodes");
        assert!(again == img, "decode(encode(image)) == image");
        let _ = img.to_rgb8();
        let _ = img.to_gray8();
    }
});
