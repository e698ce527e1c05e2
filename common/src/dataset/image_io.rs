//! Loading and checking the dataset's images, and writing them.

use std::io::Write;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, GrayImage, ImageBuffer, Luma, RgbImage};

use super::DatasetError;

pub(crate) type Depth16 = ImageBuffer<Luma<u16>, Vec<u16>>;

fn image_err(path: &Path, reason: impl Into<String>) -> DatasetError {
    DatasetError::Image { path: path.to_path_buf(), reason: reason.into() }
}

fn decode(path: &Path) -> Result<DynamicImage, DatasetError> {
    let reader = image::ImageReader::open(path)
        .map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?
        // Trust the bytes over the extension: a JPEG saved as .png should decode (and then fail the type checks
        // with a clear message) rather than fail as a "corrupt PNG".
        .with_guessed_format()
        .map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
    reader.decode().map_err(|e| image_err(path, format!("cannot decode image: {e}")))
}

fn check_size(path: &Path, w: u32, h: u32, expected: (u32, u32)) -> Result<(), DatasetError> {
    if (w, h) != expected {
        return Err(image_err(path, format!("image is {w}x{h}, calibration says {}x{}", expected.0, expected.1)));
    }
    Ok(())
}

fn kind(img: &DynamicImage) -> String {
    format!("{:?}", img.color())
}

/// 8-bit RGB colour image (PNG, or JPEG for 7-Scenes).
pub(crate) fn load_rgb(path: &Path, expected: (u32, u32)) -> Result<RgbImage, DatasetError> {
    match decode(path)? {
        DynamicImage::ImageRgb8(img) => {
            check_size(path, img.width(), img.height(), expected)?;
            Ok(img)
        }
        other => Err(image_err(path, format!("colour image must be 8-bit RGB, found {}", kind(&other)))),
    }
}

/// 16-bit grey depth image in raw units.
pub(crate) fn load_depth_raw(path: &Path, expected: (u32, u32)) -> Result<Depth16, DatasetError> {
    match decode(path)? {
        DynamicImage::ImageLuma16(img) => {
            check_size(path, img.width(), img.height(), expected)?;
            Ok(img)
        }
        DynamicImage::ImageLuma8(_) => Err(image_err(
            path,
            "depth image is 8-bit; depth must be 16-bit grey (raw = metres * depth.scale). An 8-bit depth PNG \
             means the depth was converted with the wrong scale and lost its range",
        )),
        other => Err(image_err(path, format!("depth image must be 16-bit grey, found {}", kind(&other)))),
    }
}

/// 8-bit grey mask with only 0 (static) and 255 (dynamic).
pub(crate) fn load_mask(path: &Path, expected: (u32, u32)) -> Result<GrayImage, DatasetError> {
    match decode(path)? {
        DynamicImage::ImageLuma8(img) => {
            check_size(path, img.width(), img.height(), expected)?;
            check_mask_values(&img).map_err(|reason| image_err(path, reason))?;
            Ok(img)
        }
        other => Err(image_err(path, format!("mask must be 8-bit grey, found {}", kind(&other)))),
    }
}

/// Ground-truth masks are binary; a blurred or resampled mask would make IoU figures meaningless.
pub(crate) fn check_mask_values(img: &GrayImage) -> Result<(), String> {
    match img.enumerate_pixels().find(|(_, _, p)| p[0] != 0 && p[0] != 255) {
        Some((x, y, p)) => Err(format!("mask pixel ({x}, {y}) is {}; masks hold only 0 and 255", p[0])),
        None => Ok(()),
    }
}

/// Width and height from the file header, without decoding the pixels.
pub(crate) fn image_size(path: &Path) -> Result<(u32, u32), DatasetError> {
    image::image_dimensions(path).map_err(|e| image_err(path, format!("cannot read image header: {e}")))
}

/// Writes a PNG with fast compression: the default level costs ~30x the time (340 ms against 12 ms for a
/// 640x480 7-Scenes colour + depth pair) to save 6% on colour and 33% on depth, and the simulator writes
/// thousands of frames.
pub(crate) fn save_png<P>(img: &ImageBuffer<P, Vec<P::Subpixel>>, path: &Path) -> Result<(), DatasetError>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    let file = std::fs::File::create(path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
    let mut w = std::io::BufWriter::new(file);
    let encoder = PngEncoder::new_with_quality(&mut w, CompressionType::Fast, FilterType::Adaptive);
    img.write_with_encoder(encoder).map_err(|e| image_err(path, format!("cannot write PNG: {e}")))?;
    w.flush().map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })
}
