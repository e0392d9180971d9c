//! The lab rig: the real drivers as one [`RigKind`], connected from a [`RigConfig`].

use super::clock::MonotonicClock;
use super::config::{
    AccelerometerSection, CameraSection, RigConfig, ScopeSection, ShakerSection, TriggerSection,
};
use super::frame_link::FrameLinkCamera;
use super::phantom::PhantomFolderCamera;
use crate::camera::{Camera, Clip};
use crate::error::Result;
use crate::keysight::KeysightScope;
use crate::modbus::{LabJackAccelerometer, LogOperator, ManualShaker, ModbusShaker};
use crate::rig::{Rig, RigKind};
use crate::shaker::{Drive, Shaker, ShakerLimits, ShakerStatus};
use crate::trigger_box::SerialTriggerBox;
use crate::units::Hertz;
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
    type Camera = LabCamera;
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

/// The camera the config names: the Phantom's clip folder, or a frame link.
#[derive(Debug)]
pub enum LabCamera {
    FrameLink(FrameLinkCamera),
    Phantom(Box<PhantomFolderCamera>),
}

impl Camera for LabCamera {
    async fn start(&mut self, fps: Hertz) -> Result<()> {
        match self {
            LabCamera::FrameLink(c) => c.start(fps).await,
            LabCamera::Phantom(c) => c.start(fps).await,
        }
    }

    async fn stop(&mut self) -> Result<Clip> {
        match self {
            LabCamera::FrameLink(c) => c.stop().await,
            LabCamera::Phantom(c) => c.stop().await,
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
    let camera = match &config.camera {
        CameraSection::FrameLink(c) => LabCamera::FrameLink(FrameLinkCamera::new(c.clone())),
        CameraSection::PhantomFolder(c) => {
            LabCamera::Phantom(Box::new(PhantomFolderCamera::new(c.clone())?))
        }
    };
    Ok(Rig {
        shaker,
        accelerometer,
        scope,
        trigger,
        camera,
        clock: MonotonicClock::new(epoch),
    })
}
