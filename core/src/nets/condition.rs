//! The networks' condition, per frame (`Character::condition`): the character's emotion weights,
//! then, in a conditioned cast, the one-hot of the member who speaks. The one place that knows
//! where each lies in a condition tensor `[.., emotions + members]`.

use tch::Tensor;

/// The member one-hot: the last `members` columns.
pub fn member_columns(cond: &Tensor, members: i64) -> Tensor {
    let width = *cond.size().last().expect("a condition has columns");
    cond.narrow(-1, width - members, members)
}

/// The emotion weights: every column before the last `members`.
pub fn emotion_columns(cond: &Tensor, members: i64) -> Tensor {
    let width = *cond.size().last().expect("a condition has columns");
    cond.narrow(-1, 0, width - members)
}

/// Which member a `[frames, ..]` condition names at its first frame (`None`: outside a cast, no
/// frame, or no member's column set).
pub fn speaker(cond: &Tensor, members: i64) -> Option<usize> {
    let size = cond.size();
    if members == 0 || size.len() != 2 || size[0] == 0 || size[1] < members {
        return None;
    }
    let one_hot = Vec::<f32>::try_from(member_columns(&cond.get(0), members)).ok()?;
    one_hot.iter().position(|&w| w > 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_member_columns_come_last() {
        // Two emotions, then three members; the second speaks.
        let c =
            Tensor::from_slice(&[0.5f32, 0.0, 0.0, 1.0, 0.0, 0.5, 0.0, 0.0, 1.0, 0.0]).view([2, 5]);
        assert_eq!(
            Vec::<f32>::try_from(member_columns(&c, 3).get(0)).unwrap(),
            [0.0, 1.0, 0.0]
        );
        assert_eq!(
            Vec::<f32>::try_from(emotion_columns(&c, 3).get(1)).unwrap(),
            [0.5, 0.0]
        );
        assert_eq!(speaker(&c, 3), Some(1));
        assert_eq!(speaker(&c, 0), None);
        assert_eq!(
            speaker(
                &Tensor::zeros([4, 5], (tch::Kind::Float, tch::Device::Cpu)),
                3
            ),
            None
        );
    }
}
