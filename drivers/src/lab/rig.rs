//! The lab rig: the real drivers as one [`RigKind`], connected from a [`RigConfig`].

use super::clock::MonotonicClock;
use super::config::{
    AccelerometerSection, CameraSection, RigConfig, ScopeSection, ShakerSection, TriggerSection,
};
use super::frame_link::FrameLinkCamera;
use crate::error::Result;
use crate::keysight::KeysightScope;
use crate::modbus::{LabJackAccelerometer, LogOperator, ManualShaker, ModbusShaker};
use crate::rig::{Rig, RigKind};
use crate::shaker::{Drive, Shaker, ShakerLimits, ShakerStatus};
use crate::trigger_box::SerialTriggerBox;
use crate::units::RigTime;
use std::time::Instant;

/// The lab's instrument types.
#[derive(Debug)]
pub struct Lab;

impl RigKind for Lab {
    type Shaker = LabShaker;
    type Accelerometer = LabJackAccelerometer;
    type Oscilloscope = KeysightScope;
    type Trigger = SerialTriggerBox;
    type Camera = FrameLinkCamera;
    type Clock = MonotonicClock;
}

/// The shaker the config names: a controller on Modbus, or the operator's hand.
#[derive(Debug)]
pub enum LabShaker {
    Modbus(Box<ModbusShaker>),
    Manual(Box<ManualShaker<LogOperator, LabJackAccelerometer>>),
}

impl Shaker for LabShaker {
    fn limits(&self) -> ShakerLimits {
        match self {
            LabShaker::Modbus(s) => s.limits(),
            LabShaker::Manual(s) => s.limits(),
        }
    }

    async fn set_drive(&mut self, drive: Drive) -> Result<RigTime> {
        match self {
            LabShaker::Modbus(s) => s.set_drive(drive).await,
            LabShaker::Manual(s) => s.set_drive(drive).await,
        }
    }

    async fn stop(&mut self) -> Result<()> {
        match self {
            LabShaker::Modbus(s) => s.stop().await,
            LabShaker::Manual(s) => s.stop().await,
        }
    }

    async fn status(&mut self) -> Result<ShakerStatus> {
        match self {
            LabShaker::Modbus(s) => s.status().await,
            LabShaker::Manual(s) => s.status().await,
        }
    }
}

/// Connects every instrument of `config`, all on one rig clock starting now. The shaker is
/// stopped first, so a rig always starts in its safe state.
pub async fn connect(config: &RigConfig) -> Result<Rig<Lab>> {
    let epoch = Instant::now();
    let AccelerometerSection::Labjack(daq) = &config.accelerometer;
    let accelerometer = LabJackAccelerometer::connect(daq.clone()).await?;
    let mut shaker = match &config.shaker {
        ShakerSection::ModbusTcp(c) | ShakerSection::ModbusRtu(c) => {
            LabShaker::Modbus(Box::new(ModbusShaker::connect(c.clone()).await?))
        }
        ShakerSection::Manual(c) => LabShaker::Manual(Box::new(ManualShaker::new(
            LogOperator,
            LabJackAccelerometer::connect(daq.clone()).await?,
            c.clone(),
        ))),
    };
    shaker.stop().await?;
    let ScopeSection::Keysight(scope) = &config.scope;
    let (scope, _identity) = KeysightScope::connect(scope.clone(), epoch).await?;
    let TriggerSection::SerialBox(trigger) = &config.trigger;
    let trigger = SerialTriggerBox::open(trigger.clone(), epoch).await?;
    let CameraSection::FrameLink(camera) = &config.camera;
    let camera = FrameLinkCamera::new(camera.clone());
    Ok(Rig {
        shaker,
        accelerometer,
        scope,
        trigger,
        camera,
        clock: MonotonicClock::new(epoch),
    })
}
